"""``vantage bench nav``: the navigation network's latency and the manifold
builder's throughput.

* ``latency_ms`` — ``propose()`` end to end (tensor conversion, resize, ResNet-18,
  decoding) on 420×240 frames, 2 CPU threads, for the shipped proposal network
  (its metadata gives its internal size); ``reference_full_size_ms`` is plain
  eager ResNet-18 at the full 420×240, measured in the same run.
* ``manifold_viewpoints_per_s`` — the parallel manifold builder (render +
  detect + the confidence rule) on a training world with the shipped detector,
  ``workers`` processes, timed after each worker has loaded its world; and the
  76 × 65 manifold's time projected from it.
"""

from __future__ import annotations

import platform
import time
from pathlib import Path

import numpy as np
import torch


def call_ms(fn, image, frames: int, warmup: int = 5) -> np.ndarray:
    """``fn(image)``'s wall time in ms, ``frames`` times after ``warmup`` calls."""
    for _ in range(warmup):
        fn(image)
    lat = []
    for _ in range(frames):
        t0 = time.perf_counter()
        fn(image)
        lat.append(time.perf_counter() - t0)
    return np.asarray(lat) * 1000.0


def _stats(lat_ms: np.ndarray) -> dict:
    return {"p50": round(float(np.percentile(lat_ms, 50)), 2),
            "p95": round(float(np.percentile(lat_ms, 95)), 2)}


def resnet18_reference():
    """``fn(image: uint8 [240, 420, 3])``: eager ResNet-18 (torchvision, untrained)
    on the camera's full frame, tensor conversion included. Issue 5 measured
    ResNet-18 at about 77 ms on this project's 2-core machine when it set its
    targets, and the VM's quick spells since gave 74-78 ms (README,
    Benchmarks): its time in a run says how fast the machine ran then."""
    from torchvision.models import resnet18

    from perception.navigation.policies import to_tensor

    net = resnet18(weights=None, num_classes=2).eval()

    @torch.inference_mode()
    def full_size(image):
        return net(to_tensor([image]))

    return full_size


def manifold_throughput(checkpoint: str, workers: int = 2, rows: int = 8,
                        world: str = "train", seed: int = 0) -> dict:
    """Viewpoints per second of :mod:`perception.training.manifold`'s parallel workers."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, wait

    from perception.training.manifold import ManifoldConfig, _worker_init, _worker_rows

    cfg = ManifoldConfig(world=world, seeds=(seed,), checkpoint=checkpoint)
    n_radii = cfg.n_radii
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"),
                             initializer=_worker_init,
                             initargs=(cfg.model_dump(mode="json"),)) as pool:
        # warm-up: every worker loads the world and the detector
        wait([pool.submit(_worker_rows, seed, 0, [k]) for k in range(workers)])
        t0 = time.perf_counter()
        futs = [pool.submit(_worker_rows, seed, 0, [a]) for a in range(workers, workers + rows)]
        wait(futs)
        wall = time.perf_counter() - t0
        for f in futs:
            f.result()
    n = rows * n_radii
    vps = n / wall
    return {"manifold_viewpoints": n, "manifold_wall_s": round(wall, 2),
            "manifold_viewpoints_per_s": round(vps, 1),
            "manifold_76x65_projected_s": round(76 * 65 / vps, 1),
            "manifold_workers": workers}


def bench_nav(checkpoint: str = "models/nav_proposed.pt",
              detector_checkpoint: str = "models/ssd_vgg.pt", frames: int = 100,
              manifold_rows: int = 8) -> dict:
    from perception.navigation.policies import ProposalNet, ProposalPolicy
    from perception.navigation.policy_files import load_policy
    from perception.navigation.viewpoints import LabelNormalizer

    torch.set_num_threads(2)
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (240, 420, 3), dtype=np.uint8)
    if Path(checkpoint).exists():
        policy, source = load_policy(checkpoint), checkpoint
    else:
        policy = ProposalPolicy(ProposalNet((120, 210)).eval(), LabelNormalizer())
        source = f"{checkpoint} missing: an untrained ProposalNet at 120x210 (same cost)"
    lat = call_ms(policy.propose, image, frames)
    ref = call_ms(resnet18_reference(), image, frames)
    result = {"bench": "nav", "checkpoint": source,
              "internal_hw": list(policy.net.internal_hw) if policy.net.internal_hw else None,
              "threads": torch.get_num_threads(), "frames": frames,
              "latency_ms": _stats(lat), "reference_full_size_ms": _stats(ref)}
    if Path(detector_checkpoint).exists():
        result.update(manifold_throughput(detector_checkpoint, rows=manifold_rows))
    else:
        result["manifold_viewpoints_per_s"] = None
        result["manifold_note"] = f"{detector_checkpoint} missing: manifold not measured"
    result["machine"] = f"{platform.machine()}, {torch.get_num_threads()} threads"
    return result
