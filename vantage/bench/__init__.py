"""``vantage bench NAME [--json]``: run one benchmark, print its numbers.

With ``--json`` the last line of output is one JSON object. Every benchmark
lives in this package, one module each; this table names them. ``vantage bench all`` runs
every one but the endurance runs (``soak``) in turn, each with its defaults,
and writes ``bench/results.json``
and ``bench/results.md``; a bench that fails is reported with its error, never
dropped, and makes the exit status 1.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import json

BENCHES: dict[str, tuple[str, str]] = {
    "sim": ("FDM + controller real-time factor vs bare JSBSim",
            "vantage.bench.bench_sim:bench_sim"),
    "detector": ("shipped detector: throughput (fps), latency, mAP, ECE",
                 "vantage.bench.bench_detector:bench_detector"),
    "camera": ("world render fps, SITL + 30 Hz camera real-time factor, frame latency",
               "vantage.bench.bench_camera:bench_camera"),
    "nav": ("navigation network latency (p50/p95), manifold build viewpoints/s",
            "vantage.bench.bench_nav:bench_nav"),
    "e2e": ("companion vs vantage sim --world train: frame-to-setpoint latency, detector "
            "rate, vantage companion's peak RSS", "vantage.bench.bench_e2e:bench_e2e"),
    "soak": ("the companion daemon watching for 120 sim minutes: 10 % MAVLink loss, camera "
             "stalls, pilot overrides; its RSS growth and threads",
             "vantage.bench.bench_soak:bench_soak"),
}


def setup(parser: argparse.ArgumentParser):
    parser.add_argument("name", choices=sorted(BENCHES) + ["all"],
                        help="which benchmark; all: every one but the soak (a 12-minute "
                             "endurance run, on its own), into bench/results.{json,md}")
    parser.add_argument("--json", action="store_true", help="print one JSON object, last line")
    parser.add_argument("--seconds", type=float, default=None, help="simulated seconds to fly")
    parser.add_argument("--repeats", type=int, default=None, help="best of N runs")
    parser.add_argument("--checkpoint", default=None, help="model to measure (detector, nav)")
    parser.add_argument("--data", default=None,
                        help="detector: the dataset folder whose val split measures mAP and "
                             "ECE (default: the one the checkpoint was trained on, as its "
                             "metadata names it, where present)")
    parser.add_argument("--out", default=None,
                        help="also write the JSON object to this file (all: the folder)")
    return run


def cpu_name() -> str:
    """The processor as ``/proc/cpuinfo`` names it, with its x86 family and
    model (a VM's "AMD EPYC" alone does not say which generation), else
    ``platform.processor()``: every bench result carries it, because the same
    code runs at very different speeds on the hosts a VM moves between."""
    import platform

    fields = {}
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if not line.strip():
                    break  # the first processor's block is enough
                key, _, value = line.partition(":")
                fields[key.strip()] = value.strip()
    except OSError:
        pass
    name = fields.get("model name") or platform.processor() or platform.machine()
    if "cpu family" in fields and "model" in fields:
        name += f" (family {fields['cpu family']}, model {fields['model']})"
    return name


def _load(name: str):
    module_name, func = BENCHES[name][1].split(":")
    return getattr(importlib.import_module(module_name), func)


def _run_isolated(name: str) -> dict:
    """One bench in its own ``vantage bench NAME --json`` process: its peak RSS,
    thread settings and any crash are its own."""
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "vantage.cli", "bench", name, "--json"],
                       capture_output=True, text=True)
    lines = [ln for ln in r.stdout.strip().splitlines() if ln.startswith("{")]
    if r.returncode != 0 or not lines:
        tail = (r.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"exit {r.returncode}: {tail}")
    return json.loads(lines[-1])


#: benches ``all`` leaves out: endurance runs of many minutes, run on their own
ENDURANCE = ("soak",)


def run_all(names=None, out_dir: str = "bench", progress=print, isolate: bool = True) -> dict:
    """Every bench with its defaults, each in its own process unless ``isolate``
    is False; returns (and writes) the combined results."""
    import datetime
    import os
    import platform
    import time
    import traceback

    from vantage_shared.artifacts import write_text_atomic

    results = {}
    for name in names or [n for n in BENCHES if n not in ENDURANCE]:
        progress(f"bench {name} ...")
        t0 = time.perf_counter()
        try:
            results[name] = _run_isolated(name) if isolate else _load(name)()
        except Exception as err:  # reported in the table, not dropped
            results[name] = {"bench": name, "error": f"{type(err).__name__}: {err}",
                             "traceback": traceback.format_exc(limit=3)}
        results[name]["bench_wall_s"] = round(time.perf_counter() - t0, 1)
    combined = {"date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
                "machine": f"{platform.machine()}, {os.cpu_count()} cores, {cpu_name()}, "
                           f"{platform.platform()}",
                "python": platform.python_version(), "results": results}
    write_text_atomic(os.path.join(out_dir, "results.json"), json.dumps(combined, indent=2) + "\n")
    write_text_atomic(os.path.join(out_dir, "results.md"), markdown(combined))
    return combined


#: the figures each bench's table row shows (dotted paths into its result)
HEADLINES = {
    "sim": ["rtf", "raw_jsbsim_rtf", "ratio", "rtf_mavlink"],
    "camera": ["render_fps", "rtf_camera", "frame_latency_ms.p50", "frame_latency_ms.p95"],
    "detector": ["fps", "latency_ms.p50", "latency_ms.p95", "reference_resnet18_ms.p50",
                 "map50", "map", "ece_before", "ece_after"],
    "nav": ["latency_ms.p50", "latency_ms.p95", "reference_full_size_ms.p50",
            "manifold_viewpoints_per_s", "manifold_76x65_projected_s"],
    "e2e": ["frame_to_setpoint_ms_p50", "frame_to_setpoint_ms_p95", "detector_hz",
            "peak_rss_mb"],
    "soak": ["sim_minutes", "runs", "overrides_sent", "stalls_made", "rss.growth_pct",
             "threads.max", "daemon_alive"],
}


def _dig(d: dict, path: str):
    for part in path.split("."):
        if not isinstance(d, dict) or part not in d:
            return None
        d = d[part]
    return d


def _fmt(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def markdown(combined: dict) -> str:
    lines = [f"Measured {combined['date']} on {combined['machine']} (Python "
             f"{combined['python']}), `vantage bench all`.", "",
             "| bench | figures | wall (s) |", "|---|---|---|"]
    for name, r in combined["results"].items():
        if "error" in r:
            figs = f"**failed**: {r['error']}"
        else:
            figs = ", ".join(f"{k} {_fmt(_dig(r, k))}" for k in HEADLINES.get(name, [])
                             if _dig(r, k) is not None)
        lines.append(f"| {name} | {figs} | {r.get('bench_wall_s')} |")
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    if args.name == "all":
        if any(v is not None for v in (args.seconds, args.repeats, args.checkpoint, args.data)):
            raise ValueError("bench all runs every bench with its defaults; "
                             "--seconds/--repeats/--checkpoint/--data are for one bench")
        combined = run_all(out_dir=args.out or "bench",
                           progress=(lambda m: None) if args.json else print)
        if not args.json:
            print(markdown(combined))
        print(json.dumps(combined))
        return 1 if any("error" in r for r in combined["results"].values()) else 0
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
    if args.data is not None:
        kwargs["data"] = args.data
    accepted = inspect.signature(bench).parameters
    unknown = [k for k in kwargs if k not in accepted]
    if unknown:
        raise ValueError(f"bench {args.name} takes no --{unknown[0].replace('_', '-')}")
    result = bench(**kwargs)
    result.setdefault("cpu", cpu_name())
    if not args.json:
        width = max(len(k) for k in result)
        for key, value in result.items():
            print(f"{key:<{width}}  {value}")
    line = json.dumps(result)
    if args.out:
        from vantage_shared.artifacts import write_text_atomic

        write_text_atomic(args.out, line + "\n")
    print(line)
    return 0
