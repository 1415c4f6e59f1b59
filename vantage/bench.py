"""``vantage bench NAME [--json]``: run one benchmark, print its numbers.

With ``--json`` the last line of output is one JSON object. Benchmarks live in
the package they measure; this table names them.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import json

BENCHES: dict[str, tuple[str, str]] = {
    "sim": ("FDM + controller real-time factor vs bare JSBSim", "flightsim.bench:bench_sim"),
    "detector": ("shipped detector: fps, latency, mAP, ECE", "perception.bench:bench_detector"),
    "camera": ("world render fps, SITL + 30 Hz camera real-time factor, frame latency",
               "flightsim.bench_camera:bench_camera"),
    "e2e": ("companion vs vantage sim --world train: frame-to-setpoint latency, detector "
            "rate, peak RSS", "companion.bench:bench_e2e"),
}


def setup(parser: argparse.ArgumentParser):
    parser.add_argument("name", choices=sorted(BENCHES), help="which benchmark")
    parser.add_argument("--json", action="store_true", help="print one JSON object, last line")
    parser.add_argument("--seconds", type=float, default=None, help="simulated seconds to fly")
    parser.add_argument("--repeats", type=int, default=None, help="best of N runs")
    parser.add_argument("--checkpoint", default=None, help="model to measure (detector)")
    parser.add_argument("--out", default=None, help="also write the JSON object to this file")
    return run


def run(args: argparse.Namespace) -> int:
    _, target = BENCHES[args.name]
    module_name, func = target.split(":")
    bench = getattr(importlib.import_module(module_name), func)
    kwargs = {}
    if args.seconds is not None:
        if not args.seconds > 0:
            raise ValueError("--seconds must be > 0")
        kwargs["seconds"] = args.seconds
    if args.repeats is not None:
        if args.repeats < 1:
            raise ValueError("--repeats must be >= 1")
        kwargs["repeats"] = args.repeats
    if args.checkpoint is not None:
        kwargs["checkpoint"] = args.checkpoint
    accepted = inspect.signature(bench).parameters
    unknown = [k for k in kwargs if k not in accepted]
    if unknown:
        raise ValueError(f"bench {args.name} takes no --{unknown[0].replace('_', '-')}")
    result = bench(**kwargs)
    if not args.json:
        width = max(len(k) for k in result)
        for key, value in result.items():
            print(f"{key:<{width}}  {value}")
    line = json.dumps(result)
    if args.out:
        from vantage.artifacts import write_text_atomic

        write_text_atomic(args.out, line + "\n")
    print(line)
    return 0
