"""Table I's metrics over evaluation episodes (DESIGN.md).

An episode starts where the pipeline triggers (the target detected with
confidence below ``p_thres``) and ends with the best confidence over the
viewpoints visited (a1…a4 and the end; points that did not improve are
discarded, so the final confidence is never below the initial one).

* success rate — share of episodes whose final confidence beats the initial;
* improvement rate — mean relative gain ``(final - initial) / initial`` over
  the successful episodes (0 when none succeeded);
* share ending at or above ``p_thres``.

Bootstrap confidence intervals (percentile, seeded) come with each.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Episode:
    initial: float
    final: float
    path_m: float = 0.0
    time_s: float = 0.0
    energy_j: float = 0.0
    failed: str | None = None  # a crash or timeout: counts as no improvement

    def __post_init__(self):
        for name in ("initial", "final"):
            v = getattr(self, name)
            if not (0.0 <= v <= 1.0):
                raise ValueError(f"episode {name} confidence must be in [0, 1], got {v}")
        if self.initial <= 0.0:
            raise ValueError("an episode starts with the target detected (initial > 0)")


def success_rate(eps: Sequence[Episode]) -> float:
    if not eps:
        return 0.0
    return float(np.mean([e.failed is None and e.final > e.initial for e in eps]))


def improvement_rate(eps: Sequence[Episode]) -> float:
    gains = [(e.final - e.initial) / e.initial for e in eps
             if e.failed is None and e.final > e.initial]
    return float(np.mean(gains)) if gains else 0.0


def reached_share(eps: Sequence[Episode], p_thres: float = 0.9) -> float:
    if not eps:
        return 0.0
    return float(np.mean([e.failed is None and e.final >= p_thres for e in eps]))


def bootstrap_ci(eps: Sequence[Episode], metric, n: int = 2000, seed: int = 0,
                 level: float = 0.95) -> tuple[float, float]:
    if not eps:
        return (0.0, 0.0)
    rng = np.random.default_rng(seed)
    eps = list(eps)
    vals = [metric([eps[i] for i in rng.integers(0, len(eps), len(eps))]) for _ in range(n)]
    lo, hi = np.percentile(vals, [(1 - level) / 2 * 100, (1 + level) / 2 * 100])
    return (float(lo), float(hi))


def summarize(eps: Sequence[Episode], p_thres: float = 0.9, seed: int = 0) -> dict:
    ok = [e for e in eps if e.failed is None]
    return {
        "episodes": len(eps),
        "failed": len(eps) - len(ok),
        "success_rate": success_rate(eps),
        "success_rate_ci95": bootstrap_ci(eps, success_rate, seed=seed),
        "improvement_rate": improvement_rate(eps),
        "improvement_rate_ci95": bootstrap_ci(eps, improvement_rate, seed=seed),
        "reached_p_thres": reached_share(eps, p_thres),
        "mean_path_m": float(np.mean([e.path_m for e in ok])) if ok else 0.0,
        "mean_time_s": float(np.mean([e.time_s for e in ok])) if ok else 0.0,
        "mean_energy_j": float(np.mean([e.energy_j for e in ok])) if ok else 0.0,
    }
