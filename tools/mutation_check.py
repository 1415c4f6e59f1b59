"""A small mutation check: does the test suite notice when the code is wrong?

For each target module, every mutation point is found in its syntax tree (a
comparison flipped, an arithmetic or boolean operator swapped, a ``not``
dropped, a numeric constant nudged, a ``True``/``False`` inverted); each mutant
is written over the module in a scratch copy of the repository (never in the
checkout itself), the tests that cover it run there (``pytest -x``), and the
module is put back. A mutant the tests fail on (or time out on) is
*killed*; one they pass is a *survivor*: a behaviour no assert checks.

    python tools/mutation_check.py                      # the default targets
    python tools/mutation_check.py --max-per-file 40 --out out/mutation.json
    python tools/mutation_check.py --target companion/active.py:tests/test_companion_active_unit.py

The scratch copy is removed at the end (also on Ctrl-C); the report is written
atomically. Runs are sequential: each mutant gets the whole machine.
"""

from __future__ import annotations

import argparse
import ast
import copy
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

#: module -> the test files that cover it (fast unit tests, no simulator process)
DEFAULT_TARGETS: dict[str, list[str]] = {
    "companion/active.py": ["tests/test_active_loop.py",
                            "tests/test_companion_geometry.py"],
    "flightsim/autopilot/commander.py": ["tests/test_commander.py"],
    "flightsim/autopilot/offboard.py": ["tests/test_commander.py",
                                        "tests/test_mavlink_endpoint.py"],
    "perception/navigation/viewpoints.py": ["tests/test_navigation.py"],
}

_CMP_SWAP = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt,
             ast.Eq: ast.NotEq, ast.NotEq: ast.Eq, ast.Is: ast.IsNot, ast.IsNot: ast.Is,
             ast.In: ast.NotIn, ast.NotIn: ast.In}
_BIN_SWAP = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult,
             ast.FloorDiv: ast.Mult, ast.Mod: ast.FloorDiv, ast.Pow: ast.Mult}
_BOOL_SWAP = {ast.And: ast.Or, ast.Or: ast.And}


@dataclass(frozen=True)
class Mutant:
    path: str
    index: int  # the n-th mutation point of the file, in tree-walk order
    line: int
    what: str


def _docstring_nodes(tree: ast.AST) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                ids.add(id(body[0].value))
    return ids


def _points(tree: ast.AST) -> list[tuple[ast.AST, str, object]]:
    """``(node, description, how)`` for every mutation point, in walk order."""
    skip = _docstring_nodes(tree)
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Compare):
            for i, op in enumerate(node.ops):
                if type(op) in _CMP_SWAP:
                    new = _CMP_SWAP[type(op)]
                    out.append((node, f"{type(op).__name__} -> {new.__name__}", ("cmp", i, new)))
        elif isinstance(node, ast.BinOp) and type(node.op) in _BIN_SWAP:
            new = _BIN_SWAP[type(node.op)]
            out.append((node, f"{type(node.op).__name__} -> {new.__name__}", ("bin", new)))
        elif isinstance(node, ast.AugAssign) and type(node.op) in _BIN_SWAP:
            new = _BIN_SWAP[type(node.op)]
            out.append((node, f"{type(node.op).__name__}= -> {new.__name__}=", ("aug", new)))
        elif isinstance(node, ast.BoolOp) and type(node.op) in _BOOL_SWAP:
            new = _BOOL_SWAP[type(node.op)]
            out.append((node, f"{type(node.op).__name__} -> {new.__name__}", ("bool", new)))
        elif isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.Not, ast.USub)):
            out.append((node, f"drop {type(node.op).__name__}", ("unary",)))
        elif isinstance(node, ast.Constant) and id(node) not in skip:
            v = node.value
            if isinstance(v, bool):
                out.append((node, f"{v} -> {not v}", ("const", not v)))
            elif isinstance(v, int):
                out.append((node, f"{v} -> {v + 1}", ("const", v + 1)))
            elif isinstance(v, float):
                new = 0.0 if v != 0.0 else 1.0
                out.append((node, f"{v!r} -> {new!r}", ("const", new)))
    return out


class _Apply(ast.NodeTransformer):
    def __init__(self, target: ast.AST, how):
        self.target, self.how = target, how

    def visit(self, node):
        if node is not self.target:
            return self.generic_visit(node)
        kind = self.how[0]
        if kind == "cmp":
            node.ops[self.how[1]] = self.how[2]()
        elif kind in ("bin", "aug", "bool"):
            node.op = self.how[1]()
        elif kind == "unary":
            return node.operand
        elif kind == "const":
            node.value = self.how[1]
        return node


def mutants_of(path: str, root: Path = REPO) -> tuple[ast.AST, list[Mutant]]:
    tree = ast.parse((root / path).read_text(), filename=path)
    return tree, [Mutant(path, i, getattr(n, "lineno", 0), what)
                  for i, (n, what, _) in enumerate(_points(tree))]


def mutated_source(tree: ast.AST, index: int) -> str:
    tree = copy.deepcopy(tree)
    node, _, how = _points(tree)[index]
    new = _Apply(node, how).visit(tree)
    ast.fix_missing_locations(new)
    return ast.unparse(new) + "\n"


#: what the scratch copy leaves out: history, environments, data, outputs, caches
_NOT_COPIED = shutil.ignore_patterns(".git", ".venv", "data", "out", "__pycache__", "*.pyc",
                                     ".pytest_cache", ".ruff_cache", ".import_linter_cache",
                                     ".grimp_cache", "*.state.pt")


def _pytest(root: Path, tests: list[str], timeout_s: float) -> tuple[str, float]:
    """``("pass" | "fail" | "timeout", seconds)`` of the tests against the tree at ``root``."""
    t0 = time.monotonic()
    env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1", "PYTHONPATH": str(root)}
    proc = subprocess.Popen([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
                             *tests], cwd=root, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True, env=env)
    try:
        rc = proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        return "timeout", time.monotonic() - t0
    return ("pass" if rc == 0 else "fail"), time.monotonic() - t0


def check(targets: dict[str, list[str]], max_per_file: int | None, seed: int,
          progress=print) -> dict:
    rng = random.Random(seed)
    report = {"seed": seed, "max_per_file": max_per_file, "files": {}}
    with tempfile.TemporaryDirectory(prefix="vantage-mutants-") as scratch:
        root = Path(scratch) / "repo"
        shutil.copytree(REPO, root, ignore=_NOT_COPIED)
        for path, tests in targets.items():
            report["files"][path] = _check_file(root, path, tests, max_per_file, rng, progress)
    run = sum(f["run"] for f in report["files"].values())
    survived = sum(f["survived"] for f in report["files"].values())
    report["total"] = {"run": run, "survived": survived,
                       "survival_rate": round(survived / run, 3) if run else None}
    return report


def _check_file(root: Path, path: str, tests: list[str], max_per_file: int | None,
                rng: random.Random, progress) -> dict:
    """Every (or ``max_per_file`` drawn) mutant of ``path`` against ``tests``, in
    the scratch copy at ``root``; the module is put back after the last one."""
    missing = [t for t in tests if not (root / t).exists()]
    if missing:
        raise SystemExit(f"mutation_check: {path}: no test file {', '.join(missing)}")
    original = (root / path).read_text()
    status, base_s = _pytest(root, tests, 600)
    if status != "pass":
        raise SystemExit(f"mutation_check: {path}: its tests fail before any mutation "
                         f"({status}): {' '.join(tests)}")
    tree, all_mutants = mutants_of(path, root)
    chosen = all_mutants
    if max_per_file is not None and len(all_mutants) > max_per_file:
        chosen = sorted(rng.sample(all_mutants, max_per_file), key=lambda m: m.index)
    survivors, killed = [], 0
    try:
        for n, m in enumerate(chosen, 1):
            (root / path).write_text(mutated_source(tree, m.index))
            status, _ = _pytest(root, tests, max(30.0, 4 * base_s))
            if status == "pass":
                survivors.append(asdict(m))
            else:
                killed += 1
            progress(f"{path} {n}/{len(chosen)} line {m.line} {m.what}: "
                     f"{'SURVIVED' if status == 'pass' else status}")
    finally:
        (root / path).write_text(original)
    return {
        "tests": tests, "points": len(all_mutants), "run": len(chosen), "killed": killed,
        "survived": len(survivors),
        "survival_rate": round(len(survivors) / len(chosen), 3) if chosen else None,
        "survivors": survivors, "tests_s": round(base_s, 1)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--target", action="append", default=None, metavar="MODULE:TEST[,TEST]",
                        help="a module and the test files that cover it (repeatable; "
                             "default: companion/active.py, the commander, offboard and "
                             "viewpoints with their unit tests)")
    parser.add_argument("--max-per-file", type=int, default=None,
                        help="run at most this many mutants of each file, drawn with --seed "
                             "(default: all)")
    parser.add_argument("--seed", type=int, default=0, help="draw of --max-per-file (default 0)")
    parser.add_argument("--out", type=Path, default=None, help="write the JSON report here")
    args = parser.parse_args(argv)
    targets = DEFAULT_TARGETS
    if args.target:
        targets = {}
        for t in args.target:
            module, _, tests = t.partition(":")
            if not tests:
                parser.error(f"--target {t!r}: expected MODULE:TEST[,TEST]")
            targets[module] = tests.split(",")
    report = check(targets, args.max_per_file, args.seed)
    text = json.dumps(report, indent=1)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile("w", dir=args.out.parent, delete=False) as f:
            f.write(text)
        os.replace(f.name, args.out)
    summary = {p: f"{f['survived']}/{f['run']} survived" for p, f in report["files"].items()}
    print(json.dumps({"total": report["total"], "files": summary}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
