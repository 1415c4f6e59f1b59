"""The ``vantage`` command: one thin shell of subcommands over callables.

Each subcommand lives in the package that owns it and registers here through
the :data:`COMMANDS` table: ``name -> "module:function"``, where ``function``
takes the argparse sub-parser to add its arguments to and returns the callable
``run(args) -> int`` to execute. Modules are imported only when their command
is used, so ``vantage --help`` stays fast and a missing optional dependency of
one command does not break the others.

Errors that a user can fix (bad config, bad flags, a refused command) are
printed as one line and give exit status 2; ``--debug`` shows the traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from vantage_shared.errors import UserError  # re-exported: vantage.cli.UserError

# name -> (help, "module:setup_function")
COMMANDS: dict[str, tuple[str, str]] = {
    "bench": ("measure performance (vantage bench sim --json)", "vantage.bench:setup"),
    "demo": ("fly the main user journey end to end and report it",
             "vantage.demo:setup"),
    "fly": ("fly a scripted take-off / square / landing in-process", "vantage.fly:setup_fly"),
    "sim": ("run the simulated vehicle as a PX4-compatible MAVLink autopilot",
            "flightsim.sitl:setup"),
    "data": ("render a dataset in teleport mode (vantage data detection)",
             "perception.training.dataset_detection:setup"),
    "manifold": ("build / plot confidence manifolds (vantage manifold build)",
                 "perception.training.manifold:setup"),
    "eval": ("evaluate the policies: the paper's Table I (vantage eval --mode teleport|sitl)",
             "vantage.eval_cli:setup"),
    "train": ("train a model: vantage train detector | refiner | nav",
              "perception.training.train_cli:setup_train"),
    "export": ("export a model: vantage export detector --out m.onnx (ONNX + adapter)",
               "perception.detectors.onnx_detector:setup"),
    "companion": ("the onboard daemon: active perception over MAVLink",
                  "vantage.daemon:setup"),
    "mission": ("check or fly a mission file (vantage mission check|run FILE)",
                "vantage.mission_cli:setup"),
    "world": ("inspect worlds: contact sheet, layout info, demo stream",
              "flightsim.world.world_cli:setup"),
    "view": ("watch the camera stream in a browser (MJPEG over HTTP) or save frames",
             "flightsim.camera.viewer:setup"),
}




def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(
        prog="vantage",
        description="Vantage: active perception for drones over MAVLink (SITL + companion).",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    # Only the chosen command's module is imported; the others get a stub parser
    # so that `vantage --help` lists them all.
    chosen = next((a for a in argv if not a.startswith("-")), None)
    runners = {}
    for name, (help_text, target) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            module_name, func = target.split(":")
            setup = getattr(importlib.import_module(module_name), func)
            runners[name] = setup(p)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(asctime)s %(name)s %(levelname)s: %(message)s",
    )
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(runners[args.command](args) or 0)
    except KeyboardInterrupt:
        return 130
    except (UserError, ValueError, OSError) as err:
        if args.debug:
            raise
        print(f"vantage {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
