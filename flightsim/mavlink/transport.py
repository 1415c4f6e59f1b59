"""The MAVLink transport: UDP links, signing state, ``.tlog`` files.

A :class:`MavlinkInstance` is one PX4 MAVLink instance (socket, default target, peers,
per-link stream intervals, sequence numbers and signing state);
:func:`px4_links` builds PX4 SITL's two. Nothing here knows about the vehicle.
"""

from __future__ import annotations

import socket
import struct
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from flightsim.mavlink import telemetry
from vantage_shared.mavlink_signing import SIGNING_EPOCH_S


class TlogWriter:
    """pymavlink's ``.tlog``: each packet prefixed by a big-endian µs timestamp."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")  # noqa: SIM115 - closed in close()

    def write(self, time_us: int, buf: bytes) -> None:
        self._f.write(struct.pack(">Q", time_us) + bytes(buf))

    def close(self) -> None:
        self._f.close()


class MavlinkInstance:
    """One PX4 MAVLink instance: a UDP socket, its default target, its peers,
    its stream rates, its own sequence numbers and signing state."""

    def __init__(self, name: str, bind: tuple[str, int], target: tuple[str, int] | None,
                 rates_hz: dict[str, float], sysid: int, compid: int, link_id: int,
                 signing_key: bytes | None, sock: socket.socket | None = None):
        self.name = name
        self.target = target
        if sock is None:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            # no SO_REUSEADDR: on Linux it would let a second vehicle with the same
            # instance share the port silently; a clash must be an error
            try:
                sock.bind(bind)
            except OSError as err:
                sock.close()
                raise OSError(f"cannot bind the {name} link to udp {bind[0]}:{bind[1]} "
                              f"({err.strerror}); is another vehicle using --instance "
                              f"with these ports?") from None
        sock.setblocking(False)
        self.sock = sock
        self.peers: dict[tuple[str, int], int] = {}
        self.intervals_us = {k: (int(1e6 / v) if v > 0 else -1) for k, v in rates_hz.items()}
        self.default_intervals_us = dict(self.intervals_us)
        self.next_due_us = {k: 0 for k in rates_hz}
        self.tx = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.rx = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.rx.robust_parsing = True
        if signing_key is not None:
            ts = int((time.time() - SIGNING_EPOCH_S) * 1e5)
            for m in (self.tx, self.rx):
                m.signing.secret_key = signing_key
                m.signing.link_id = link_id
                m.signing.timestamp = ts
            self.tx.signing.sign_outgoing = True

    def destinations(self):
        if self.target is not None:
            yield self.target
        for addr in self.peers:
            if addr != self.target:
                yield addr

    def close(self) -> None:
        self.sock.close()





def px4_ports(instance: int = 0, *, api_port: int | None = None, gcs_port: int | None = None,
              api_target: int | None = None,
              gcs_target: int | None = None) -> tuple[int, int, int, int]:
    """PX4 SITL's UDP ports for vehicle ``instance``, the ones given overriding
    them: (API local 14580+I, GCS local 18570+I, API target 14540+I, GCS target
    14550). A local port 0 is one the OS picks; a target 0 is none."""
    return (14580 + instance if api_port is None else api_port,
            18570 + instance if gcs_port is None else gcs_port,
            14540 + instance if api_target is None else api_target,
            14550 if gcs_target is None else gcs_target)


def px4_links(instance: int = 0, *, host: str = "127.0.0.1", signing_key: bytes | None = None,
              api_port: int | None = None, gcs_port: int | None = None,
              api_target: int | None = None,
              gcs_target: int | None = None) -> list[MavlinkInstance]:
    """PX4 SITL's two MAVLink instances for vehicle ``instance``:

    * offboard API: local port 14580+I → 127.0.0.1:14540+I, onboard rates;
    * ground station: local port 18570+I → 127.0.0.1:14550, normal rates.

    Ports can be overridden (:func:`px4_ports`; tests use 0, the OS's).
    """
    sysid = 1 + instance
    api_port, gcs_port, api_target, gcs_target = px4_ports(
        instance, api_port=api_port, gcs_port=gcs_port, api_target=api_target,
        gcs_target=gcs_target)
    return [
        MavlinkInstance("api", (host, api_port), (host, api_target) if api_target else None,
             telemetry.ONBOARD_RATES_HZ, sysid, 1, 0, signing_key),
        MavlinkInstance("gcs", (host, gcs_port), (host, gcs_target) if gcs_target else None,
             telemetry.NORMAL_RATES_HZ, sysid, 1, 1, signing_key),
    ]
