"""A UDP relay that drops a share of the datagrams, delays the rest and can be
paused (a stalled stream): the faults between a vehicle and its companion, for
the SITL tests and ``vantage bench soak``."""

from __future__ import annotations

import socket


class LossyProxy:
    """A UDP relay between the sim's API link and the companion that drops a share
    of the datagrams and delays the rest (both directions), seeded; ``paused``
    drops everything (a stalled stream).

    The sim sends to ``sim_side_port``; the relay forwards to the companion at
    ``("127.0.0.1", client_port)`` from its other socket, and what the companion
    answers goes back to the sim at ``sim_addr`` (known once the sim has sent)."""

    def __init__(self, client_port: int, loss: float = 0.0, delay_s: float = 0.0,
                 seed: int = 0):
        import heapq
        import random
        import select
        import threading
        import time

        self._heapq, self._select, self._time = heapq, select, time
        self.loss, self.delay_s = loss, delay_s
        self.rng = random.Random(seed)
        self.paused = False
        # raw camera frames are ~300 kB bursts of 60 kB datagrams: a default-sized
        # receive buffer (~200 kB) overflows while this thread waits for the GIL,
        # and one lost chunk loses the frame; 8 MB and draining every datagram per
        # wake-up keeps the relay lossless unless told otherwise
        self.a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # sim side
        self.b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # companion side
        for sock in (self.a, self.b):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 8 << 20)
            sock.bind(("127.0.0.1", 0))
            sock.setblocking(False)
        self.sim_side_port = self.a.getsockname()[1]
        self.client = ("127.0.0.1", client_port)
        self.sim_addr = None
        self.queue: list = []
        self.passed = self.dropped = 0
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _loop(self):
        seq = 0
        while not self._stop.is_set():
            now = self._time.monotonic()
            while self.queue and self.queue[0][0] <= now:
                _, _, sock, data, dest = self._heapq.heappop(self.queue)
                try:
                    sock.sendto(data, dest)
                except OSError:
                    pass
            wait = 0.005 if self.queue else 0.05
            r, _, _ = self._select.select([self.a, self.b], [], [], wait)
            for s in r:
                while True:  # drain: everything that arrived since the last wake-up
                    try:
                        data, addr = s.recvfrom(65536)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        break  # closed
                    if s is self.a:
                        self.sim_addr = addr
                        out, dest = self.b, self.client
                    else:
                        if self.sim_addr is None:
                            continue
                        out, dest = self.a, self.sim_addr
                    if self.paused or self.rng.random() < self.loss:
                        self.dropped += 1
                        continue
                    self.passed += 1
                    seq += 1
                    if self.delay_s <= 0:
                        try:
                            out.sendto(data, dest)
                        except OSError:
                            pass
                        continue
                    self._heapq.heappush(self.queue, (now + self.delay_s, seq, out, data, dest))

    def close(self):
        self._stop.set()
        self.thread.join(2)
        self.a.close()
        self.b.close()
