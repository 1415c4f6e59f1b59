"""Collisions between the flying vehicle and the world, swept between poses.

The vehicle is a sphere body (``radius_m``) in the world's collision client
(never rendered) that follows the FDM's position. Each
check moves it along the segment from the previous position to the new one in
steps of at most ``radius_m / 2`` and asks pybullet for contacts at every step,
after a broad-phase query on the swept box, so a fast vehicle cannot pass
through a thin pole between two checks, however far apart they are. (A sphere
swept in half-radius steps leaves slivers at most 3 % of the radius deep.)

The ground is not an obstacle here: JSBSim's landing gear owns ground contact.

::

    checker = CollisionChecker(world)
    hit = checker.check(prev_pos_ned_m, pos_ned_m)   # None or "collision with tree ..."
    loop.observers.append(checker)                    # on_step(sim, commander)
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence

import numpy as np
import pybullet as pb

from flightsim.world.scene import World
from vantage_shared.frames import ned_to_enu

log = logging.getLogger(__name__)


class CollisionChecker:
    def __init__(self, world: World, radius_m: float = 0.3):
        if not radius_m > 0:
            raise ValueError(f"radius_m must be > 0, got {radius_m}")
        self.world = world
        self.radius_m = float(radius_m)
        c = world.collision_client
        shape = pb.createCollisionShape(pb.GEOM_SPHERE, radius=self.radius_m, physicsClientId=c)
        self.body_id = pb.createMultiBody(0.0, shape, -1, (0.0, 0.0, -100.0),
                                          physicsClientId=c)
        self._names = {}
        for obj in world.objects:
            for b in obj.collision_ids:
                self._names[b] = obj
        self.collisions = 0
        self._prev: tuple[float, float, float] | None = None
        self._in_contact = False

    def describe(self, body: int, pos_ned_m: Sequence[float]) -> str:
        obj = self._names.get(body)
        what = f"{obj.kind} ({obj.spec.style})" if obj else f"body {body}"
        n, e, d = pos_ned_m
        return f"collision with {what} at N {n:.1f} E {e:.1f} D {d:.1f} m"

    def check(self, prev_pos_ned_m: Sequence[float], pos_ned_m: Sequence[float]) -> str | None:
        """First contact of the vehicle sphere swept from ``prev_pos_ned_m`` to
        ``pos_ned_m`` (local NED, m): a one-line description, or None."""
        c = self.world.collision_client
        a = np.asarray(prev_pos_ned_m, dtype=float)
        b = np.asarray(pos_ned_m, dtype=float)
        if not (np.isfinite(a).all() and np.isfinite(b).all()):
            raise ValueError(f"positions must be finite, got {tuple(a)} -> {tuple(b)}")
        r = self.radius_m
        ea, eb = np.array(ned_to_enu(a)), np.array(ned_to_enu(b))
        lo, hi = np.minimum(ea, eb) - r, np.maximum(ea, eb) + r
        found = pb.getOverlappingObjects(lo.tolist(), hi.tolist(), physicsClientId=c) or []
        # world objects only (not other vehicles' spheres, not test markers)
        candidates = sorted({bid for bid, _ in found if bid in self._names})
        hit = None
        if candidates:
            steps = max(1, math.ceil(np.linalg.norm(b - a) / (0.5 * r)))
            for k in range(steps + 1):
                p = a + (b - a) * (k / steps)
                pb.resetBasePositionAndOrientation(self.body_id, ned_to_enu(p), (0, 0, 0, 1),
                                                   physicsClientId=c)
                for body in candidates:
                    if pb.getClosestPoints(self.body_id, body, 0.0, physicsClientId=c):
                        hit = self.describe(body, p)
                        break
                if hit:
                    break
        if not hit:
            pb.resetBasePositionAndOrientation(self.body_id, ned_to_enu(b), (0, 0, 0, 1),
                                               physicsClientId=c)
        return hit

    def on_step(self, sim, commander=None) -> None:
        """Step observer: check the path since the last call; report a new contact
        once (``commander.report_collision(text)`` when the commander has it)."""
        pos = sim.state().pos_ned_m
        prev = self._prev if self._prev is not None else pos
        self._prev = pos
        hit = self.check(prev, pos)
        if hit and not self._in_contact:
            self.collisions += 1
            log.warning(hit)
            report = getattr(commander, "report_collision", None)
            if report is not None:
                report(hit)
        self._in_contact = hit is not None
