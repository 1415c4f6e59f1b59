"""``vantage eval``: the paper's Table I, teleported (``--mode teleport``,
:mod:`perception.evaluation.eval_teleport`) or flown (``--mode sitl``, :mod:`vantage.eval_sitl`)."""

from __future__ import annotations

import argparse
import os

from perception.evaluation import eval_teleport
from vantage_shared.errors import UserError


def setup(parser: argparse.ArgumentParser):
    from vantage.eval_sitl import POLICIES, SITL_FLAGS

    eval_teleport.add_arguments(parser, modes=("teleport", "sitl"), policies=POLICIES + ("oracle",))
    g = parser.add_argument_group(
        "flown (--mode sitl)",
        "each (spawn, policy) is flown by vantage sim + vantage companion processes; "
        "spawns of one world, a few at a time, make a job (one sim, one companion)")
    # a job (a sim at speed factor 8 and a companion) keeps about 0.8 of a core busy,
    # so one job per core; the config's own default (1) is for calls from Python
    g.add_argument("--workers", type=int, default=max(1, os.cpu_count() or 2),
                   help="jobs at once (each runs a sim and a companion; default: one per core)")
    SITL_FLAGS.add_to(g)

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
