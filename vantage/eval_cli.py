"""``vantage eval``: the paper's Table I, teleported (``--mode teleport``,
:mod:`perception.evaluation.eval_teleport`) or flown (``--mode sitl``, :mod:`vantage.eval_sitl`)."""

from __future__ import annotations

import argparse
import os

from perception.evaluation import eval_teleport
from vantage_shared.errors import UserError


def setup(parser: argparse.ArgumentParser):
    from vantage.eval_sitl import POLICIES

    eval_teleport.add_arguments(parser, modes=("teleport", "sitl"), policies=POLICIES + ("oracle",))
    g = parser.add_argument_group(
        "flown (--mode sitl)",
        "each (spawn, policy) is flown by vantage sim + vantage companion processes; "
        "spawns of one world, a few at a time, make a job (one sim, one companion)")
    # a job (sim at speed factor 8 + companion) keeps ~0.8 of a core busy: on 2 cores,
    # 100 x 4 episodes took 30.5 min with 1 worker and 18.3 min with 2 (16 Dec)
    g.add_argument("--workers", type=int, default=max(1, os.cpu_count() or 2),
                   help="jobs at once (each runs a sim and a companion; default: one per core)")
    g.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="local worker threads, or Ray tasks")
    g.add_argument("--address", dest="ray_address", default=None,
                   help="Ray cluster address (--backend ray; default: a local Ray instance)")
    g.add_argument("--speed-factor", type=float, default=8.0,
                   help="sim time per wall time (0: as fast as the machine allows)")
    g.add_argument("--camera-fps", type=float, default=2.0,
                   help="camera rate in flight, frames per sim second (the companion "
                        "detects at the stops only; 30 as in the demo costs sim speed)")
    g.add_argument("--spawns-per-job", type=int, default=5,
                   help="spawns of one world flown by one sim and companion (default 5)")
    g.add_argument("--wind", type=float, nargs=3, default=None, metavar=("N", "E", "D"),
                   help="steady wind, m/s NED (where the air blows to)")
    g.add_argument("--turbulence", choices=["none", "light", "moderate", "severe"],
                   default=None, help="Dryden turbulence (default the vehicle file's)")

    def run(args) -> int:
        if args.mode == "sitl":
            if args.policies and "oracle" in args.policies:
                raise UserError("oracle (every move rendered from the spawn) is teleport only: "
                                "use --mode teleport")
            from vantage.eval_sitl import run_cli

            return run_cli(args)
        if args.policies and "proposed_multi" in args.policies:
            raise UserError("proposed_multi (repeat until the threshold) is flown only: "
                            "use --mode sitl")
        return eval_teleport.run_cli(args)

    return run
