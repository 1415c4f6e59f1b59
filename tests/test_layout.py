"""The layout's rules: what may import what (the rest is in .importlinter,
checked by ``lint-imports`` in ``make test``)."""

import subprocess
import sys
from pathlib import Path

import grimp
import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("vantage", "mission", "companion", "perception", "flightsim", "vantage_shared")


def _cycles(graph) -> list[list[str]]:
    """Strongly connected groups of more than one module (Tarjan, iterative)."""
    index, low, on_stack, stack, out = {}, {}, set(), [], []
    counter = 0
    for root in sorted(graph.modules):
        if root in index:
            continue
        work = [(root, iter(sorted(graph.find_modules_directly_imported_by(root))))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            for child in children:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(
                        graph.find_modules_directly_imported_by(child)))))
                    break
                if child in on_stack:
                    low[node] = min(low[node], index[child])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    group = []
                    while True:
                        m = stack.pop()
                        on_stack.discard(m)
                        group.append(m)
                        if m == node:
                            break
                    if len(group) > 1:
                        out.append(sorted(group))
    return out


def test_no_module_imports_itself_through_others():
    graph = grimp.build_graph(*PACKAGES, exclude_type_checking_imports=True)
    cycles = _cycles(graph)
    assert not cycles, "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)


def test_the_cycle_finder_finds_a_cycle():
    class Graph:
        modules = {"a", "b", "c", "d"}
        edges = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}

        def find_modules_directly_imported_by(self, m):
            return self.edges[m]

    assert _cycles(Graph()) == [["a", "b", "c"]]


# every module a companion computer runs: the onboard code, its missions, the
# detectors and navigation policies it loads, and the shared lower layer
ONBOARD = ("companion", "mission", "perception.detectors", "perception.navigation",
           "vantage_shared")

_IMPORT_ALL_WITHOUT_SIMULATOR = """
import importlib, importlib.abc, pkgutil, sys

class NoSimulator(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("jsbsim", "pybullet", "pybullet_data", "flightsim"):
            raise ModuleNotFoundError(f"No module named {name!r} (absent on a companion)")
        return None

sys.meta_path.insert(0, NoSimulator())
count = 0
for pkg in sys.argv[1:]:
    mod = importlib.import_module(pkg)
    count += 1
    for info in pkgutil.walk_packages(mod.__path__, pkg + "."):
        importlib.import_module(info.name)
        count += 1
print(count)
"""


@pytest.mark.timeout(600)  # its subprocess limit: 300 s
def test_the_onboard_code_imports_without_the_simulator():
    r = subprocess.run([sys.executable, "-c", _IMPORT_ALL_WITHOUT_SIMULATOR, *ONBOARD],
                       cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert int(r.stdout.split()[-1]) >= 25, r.stdout  # every module was imported


@pytest.mark.parametrize("module", ["flightsim.world.scene", "jsbsim"])
def test_the_blocker_blocks_the_simulator(module):
    r = subprocess.run([sys.executable, "-c",
                        _IMPORT_ALL_WITHOUT_SIMULATOR.replace("count = 0", f"import {module}")],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode != 0 and "absent on a companion" in r.stderr
