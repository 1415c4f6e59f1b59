"""What the benches measure (unit-sized: no sim, no model)."""

import subprocess
import sys

import numpy as np


def test_bench_detector_fps_is_throughput_not_one_over_the_median_latency():
    import time

    from vantage.bench.bench_detector import _timed

    class Stalling:
        """Three calls of 10 ms, then one of 100 ms, over and over."""

        calls = 0

        def detect(self, image):
            Stalling.calls += 1
            time.sleep(0.1 if Stalling.calls % 4 == 0 else 0.01)

    fps, lat_ms = _timed(Stalling(), [None] * 10, 8)  # after 10 warm-up calls: 8 timed
    assert len(lat_ms) == 8 and np.median(lat_ms) < 0.1 * 1000
    # 8 frames took at least 6 x 10 ms + 2 x 100 ms (a sleep is never shorter), so
    # at most 8 / 0.26 = 30.8 fps; 1000 / median latency would say about 100
    assert 0 < fps <= 8 / 0.26


def test_bench_e2e_reads_the_memory_of_the_process_it_names():
    from vantage.bench.bench_e2e import proc_memory_mb

    def holding(mb: int) -> subprocess.Popen:
        """A child that touches ``mb`` MB and waits."""
        code = (f"import sys; x = bytearray({mb} << 20); x[::4096] = b'1' * len(x[::4096]); "
                "print('ready', flush=True); sys.stdin.read()")
        child = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                                 stdout=subprocess.PIPE, text=True)
        assert child.stdout.readline().strip() == "ready"
        return child

    small, big = holding(100), holding(400)
    try:
        figures = {mb: proc_memory_mb(c.pid) for mb, c in ((100, small), (400, big))}
    finally:
        for c in (small, big):
            c.stdin.close()
            c.wait(10)
    # each child's own figures (an interpreter is ~10 MB more), not this process's
    for mb, mem in figures.items():
        assert mb <= mem["VmRSS"] <= mem["VmHWM"] < mb + 60, figures
