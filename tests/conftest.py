"""Shared fixtures: an in-process SITL with a pymavlink client on free ports."""

from __future__ import annotations

import pytest

from vantage_shared.net import local_port


class Harness:
    """A :class:`flightsim.sitl.Sitl` stepped by the test, and a pymavlink client
    on its API link. ``pump(seconds, until)`` advances sim time tick by tick and
    feeds the client everything that arrived; nothing runs in the background."""

    def __init__(self, **options):
        from pymavlink import mavutil

        from flightsim.sitl import Sitl, SitlOptions

        # the client's socket first, on a port the OS picks; the vehicle sends to it
        self.client = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255,
                                                 source_component=190, dialect="common")
        self.api_target = local_port(self.client)
        opts = dict(speed_factor=0, api_port=0, gcs_port=0, api_target=self.api_target,
                    gcs_target=0)
        opts.update(options)
        try:
            self.sitl = Sitl(SitlOptions(**opts))
        except BaseException:
            self.client.close()
            raise
        self.sim = self.sitl.sim
        self.commander = self.sitl.commander
        self.endpoint = self.sitl.endpoint
        self.mav = self.client.mav
        self.received: list = []
        self.keep = False
        # a udpin client answers whoever it last heard from: wait for the vehicle
        if self.wait("HEARTBEAT", 1.5) is None:
            raise RuntimeError("no heartbeat from the in-process vehicle")

    def pump(self, seconds: float, until=None):
        """Run ``seconds`` of sim time; return the first message for which
        ``until(msg)`` is true (None if none came)."""
        end_us = self.sim.time_us + int(seconds * 1e6)
        while self.sim.time_us < end_us:
            self.sitl.tick()
            while True:
                m = self.client.recv_match(blocking=False)
                if m is None:
                    break
                if self.keep:
                    self.received.append(m)
                if until is not None and until(m):
                    return m
        return None

    def wait(self, msg_type: str, seconds: float = 2.0, cond=None):
        return self.pump(seconds, lambda m: m.get_type() == msg_type and (cond is None
                                                                           or cond(m)))

    def command(self, command: int, *params, seconds: float = 2.0):
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(1, 1, command, 0, *p)
        return self.wait("COMMAND_ACK", seconds, lambda m: m.command == command)

    def close(self):
        self.client.close()
        self.sitl.close()


@pytest.fixture
def harness():
    h = Harness()
    try:
        yield h
    finally:
        h.close()


@pytest.fixture
def make_harness():
    made = []

    def make(**options):
        h = Harness(**options)
        made.append(h)
        return h

    try:
        yield make
    finally:
        for h in made:
            h.close()
