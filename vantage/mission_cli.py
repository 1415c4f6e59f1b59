"""``vantage mission check FILE`` / ``vantage mission run FILE --connect ... --video ...``."""

from __future__ import annotations

import argparse


def setup(parser: argparse.ArgumentParser):
    from vantage.daemon import add_common

    parser.add_argument("action", choices=["check", "run"])
    parser.add_argument("file", help="mission YAML")
    add_common(parser)
    return run_cli


def run_cli(args) -> int:
    from mission.schema import load_mission

    mission = load_mission(args.file)  # every problem, one line each (ConfigError)
    if args.action == "check":
        kinds = ", ".join(k for k, _ in mission.steps)
        print(f"{args.file}: ok: mission {mission.name!r}, {len(mission.steps)} steps ({kinds})")
        from mission.runner import autopilot_fence

        fence = autopilot_fence(mission)
        if fence:
            print("  autopilot fence while it flies: " + ", ".join(
                f"{k} {v:g}" for k, v in fence.items())
                + f" ({mission.geofence.fc_action}); put back once disarmed")
        else:
            print("  autopilot fence: left as it is (fc_action: none)")
        return 0
    from companion.link import CompanionError
    from vantage.daemon import serve
    from vantage_shared.errors import UserError

    try:
        return serve(args, mission)
    except CompanionError as err:
        raise UserError(str(err)) from None
