"""``vantage data detection``: render a COCO detection dataset in teleport mode.

Viewpoints are sampled as the paper does — on the 76-angle × 65-radius grid
around each target (radii up to 60 m), at several altitudes, the camera aimed
at the target (with a random aim offset, so targets appear anywhere in the
frame) — plus a share of random poses. Every visible target in an image is
annotated with its visible box from the segmentation buffer, its distance, its
visible fraction (the share of its in-frame silhouette that nothing hides) and
its in-frame fraction (the share of its whole silhouette inside the frame);
boxes too small or too little seen to be fair are marked ``iscrowd`` (ignored
by COCO evaluation): under ``min_box_px``, or where the share of the whole
target the image shows (visible × in-frame) is under ``min_visible_fraction``,
so a person cut by the frame's border to one arm is ignored as one hidden
behind a car to one arm is. The split is by world: train seeds
and val seeds never share a layout.

Resumable: each image and its annotation shard are written atomically and
skipped when present; the COCO files and the ``dataset.json`` sidecar are
written at the end. Parallel: render jobs (25 images of one world) run in local
worker processes (``--workers``, the default) or as Ray tasks (``--backend
ray``, on a local instance or a cluster at ``--address``). Either way a job
returns its images and records and this process writes them, so a cluster's
workers need no shared disk, and both backends write the same dataset.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import math
import multiprocessing as mp
import subprocess
import sys
from pathlib import Path

import numpy as np
from pydantic import Field, model_validator

from perception.training.coco import coco_dict, write_coco
from vantage_shared.artifacts import write_bytes_atomic, write_text_atomic
from vantage_shared.config_cli import ConfigFlags
from vantage_shared.configfile import StrictModel

CLASSES = ("car", "person")


class DetectionDatasetConfig(StrictModel):
    world: str = "train"
    train_seeds: tuple[int, ...] = (0, 1, 2, 3)
    val_seeds: tuple[int, ...] = (100, 101)
    images_per_world: int = Field(700, ge=1, le=100_000, description="images of each train "
                                                                     "world")
    val_images_per_world: int = Field(300, ge=1, le=100_000, description="images of each val "
                                                                         "world")
    n_angles: int = Field(76, ge=2)
    n_radii: int = Field(65, ge=1)
    min_radius_m: float = Field(4.0, gt=0)
    max_radius_m: float = Field(60.0, gt=0)
    altitudes_m: tuple[float, ...] = (3.0, 6.0, 10.0, 15.0)
    random_pose_fraction: float = Field(0.15, ge=0, le=1)
    aim_jitter: float = Field(0.0625, ge=0, le=0.5,
                              description="aim offset, as a fraction of the target distance")
    min_box_px: int = Field(3, ge=1, description="smaller visible boxes are ignored")
    min_visible_fraction: float = Field(0.2, ge=0, le=1, description=(
        "a box whose target the image shows less of (occlusion and the frame's border "
        "both count: visible_fraction x in_frame_fraction) is ignored"))
    seed: int = Field(0, description="the viewpoint sampling's seed")

    @model_validator(mode="after")
    def _split_by_world(self):
        shared = sorted(set(self.train_seeds) & set(self.val_seeds))
        if shared:
            raise ValueError(f"train_seeds and val_seeds share worlds {shared}: the split "
                             "is by world, so a val world must never be trained on")
        for name in ("train_seeds", "val_seeds"):
            seeds = getattr(self, name)
            twice = sorted({s for s in seeds if seeds.count(s) > 1})
            if twice:
                raise ValueError(f"{name} lists worlds {twice} more than once")
        return self


def _code_version() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=5, cwd=Path(__file__).parent).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def sample_pose(world, cfg: DetectionDatasetConfig, rng: np.random.Generator):
    """One camera pose: on the paper's grid around a random target, or random."""
    from vantage_shared.camera_model import CameraPose

    if rng.uniform() < cfg.random_pose_fraction or not world.targets:
        r = world.config.spawn_radius_m
        n, e = rng.uniform(-r, r, 2)
        alt = rng.uniform(min(cfg.altitudes_m), max(cfg.altitudes_m))
        yaw = rng.uniform(-math.pi, math.pi)
        pitch = -math.radians(rng.uniform(8.0, 50.0))
        return CameraPose.from_gimbal((n, e, -alt), yaw, pitch)
    target = world.targets[int(rng.integers(len(world.targets)))]
    angle = int(rng.integers(cfg.n_angles)) * 2.0 * math.pi / cfg.n_angles
    radius = float(np.linspace(cfg.min_radius_m, cfg.max_radius_m, cfg.n_radii)
                   [int(rng.integers(cfg.n_radii))])
    alt = float(cfg.altitudes_m[int(rng.integers(len(cfg.altitudes_m)))])
    c = target.center_ned_m
    eye = (c[0] + radius * math.cos(angle), c[1] + radius * math.sin(angle), -alt)
    dist = math.dist(eye, c)
    j = cfg.aim_jitter * dist
    aim = (c[0] + rng.uniform(-j, j), c[1] + rng.uniform(-j, j),
           c[2] + rng.uniform(-j, j) * 0.5)
    return CameraPose.look_at(eye, aim)


def annotate(shot, cfg: DetectionDatasetConfig) -> list[dict]:
    anns = []
    for t in shot.targets:
        if t.bbox_xyxy is None:
            continue
        x1, y1, x2, y2 = t.bbox_xyxy
        w, h = x2 - x1, y2 - y1
        # in_frame_fraction is None for a target straddling the camera plane:
        # its truncation is not measured, and occlusion alone decides
        in_frame = 1.0 if t.in_frame_fraction is None else t.in_frame_fraction
        seen = t.visible_fraction * in_frame
        ignore = min(w, h) < cfg.min_box_px or seen < cfg.min_visible_fraction
        ann = {"category_id": CLASSES.index(t.cls) + 1, "bbox": [x1, y1, w, h],
               "area": float(w * h), "iscrowd": int(ignore),
               "distance_m": round(t.distance_m, 3),
               "visible_fraction": round(t.visible_fraction, 4),
               "target_id": t.target_id}
        if t.in_frame_fraction is not None:
            ann["in_frame_fraction"] = round(t.in_frame_fraction, 4)
        anns.append(ann)
    return anns


_WORLD_CACHE: dict = {}
JOB_IMAGES = 25  # images a render job: one world load serves them


def _render_job(job: tuple) -> list[tuple[str, bytes, dict]]:
    """Render images ``indices`` of world ``world_seed``: ``(name, PNG bytes,
    record)`` each. Plain data in and out (a worker process or a Ray task); the
    world's config travels in the job, so a cluster's workers need no file."""
    from PIL import Image

    from flightsim.world.scene import World
    from flightsim.world.world_config import WorldConfig

    world_dict, cfg_dict, split, world_seed, indices = job
    cfg = DetectionDatasetConfig.model_validate(cfg_dict)
    key = (json.dumps(world_dict, sort_keys=True), world_seed)
    if key not in _WORLD_CACHE:
        for w in _WORLD_CACHE.values():
            w.close()
        _WORLD_CACHE.clear()
        _WORLD_CACHE[key] = World(WorldConfig.model_validate(world_dict), seed=world_seed)
    world = _WORLD_CACHE[key]
    rendered = []
    for i in indices:
        name = f"{split}_w{world_seed}_{i:05d}"
        rng = np.random.default_rng([cfg.seed, world_seed, i])
        pose = sample_pose(world, cfg, rng)
        shot = world.render(pose)
        buf = io.BytesIO()
        Image.fromarray(shot.image).save(buf, format="PNG", compress_level=3)
        record = {"file_name": f"{name}.png", "split": split, "world_seed": world_seed,
                  "width": shot.image.shape[1], "height": shot.image.shape[0],
                  "camera_pos_ned_m": list(pose.pos_ned_m), "annotations": annotate(shot, cfg)}
        rendered.append((name, buf.getvalue(), record))
    return rendered


def _write(out: Path, rendered: list[tuple[str, bytes, dict]]) -> int:
    """A job's images and shards, each atomically; the shard last (it marks the
    image done). Returns how many."""
    for name, png, record in rendered:
        write_bytes_atomic(out / "images" / f"{name}.png", png)
        write_text_atomic(out / "shards" / f"{name}.json", json.dumps(record))
    return len(rendered)


def _render_ray(jobs: list[tuple], out: Path, workers: int, address: str | None, bar) -> None:
    from vantage_shared.cluster import completed, ray_session

    with ray_session(address, workers) as ray:
        task = ray.remote(num_cpus=1, max_retries=2)(_render_job)
        refs = {task.remote(job): job for job in jobs}
        failed = []
        for ref, rendered, err in completed(ray, list(refs)):
            if err is not None:
                _, _, split, seed, indices = refs[ref]
                failed.append(f"{split} world {seed}, images {indices[0]}-{indices[-1]}: "
                              f"{type(err).__name__}: {err}")
                continue
            bar.update(_write(out, rendered))
        if failed:  # what was rendered is kept: a rerun renders only the rest
            raise RuntimeError(f"{len(failed)} of {len(jobs)} render jobs failed on Ray "
                               f"(rerun to render just those); the first: {failed[0]}")


def build(cfg: DetectionDatasetConfig, out: str | Path, workers: int = 2,
          progress: bool = True, command: str | None = None, backend: str = "local",
          address: str | None = None) -> dict:
    """Render (or finish rendering) the dataset into ``out``; write COCO + sidecar.

    ``backend`` "local": ``workers`` processes (1: this one); "ray": Ray tasks, on
    a local instance of ``workers`` CPUs or the cluster at ``address``."""
    from tqdm import tqdm

    from flightsim.world.world_config import load_world_config

    if backend not in ("local", "ray"):
        raise ValueError(f"backend {backend!r}: local or ray")
    if address and backend != "ray":
        raise ValueError("a Ray address (--address) is for the ray backend (--backend ray)")
    world_dict = load_world_config(cfg.world).model_dump(mode="json")  # before any file
    out = Path(out)
    (out / "shards").mkdir(parents=True, exist_ok=True)
    (out / "images").mkdir(parents=True, exist_ok=True)
    cfg_json = cfg.model_dump(mode="json")
    if (out / "config.json").exists():
        old = json.loads((out / "config.json").read_text())
        if old != cfg_json:
            raise ValueError(f"{out}: holds a dataset made with a different config; "
                             "use another folder or the same config to resume")
    else:
        write_text_atomic(out / "config.json", json.dumps(cfg_json, indent=2))
    jobs = []
    per_world = {"train": cfg.images_per_world, "val": cfg.val_images_per_world}
    for split, seeds in (("train", cfg.train_seeds), ("val", cfg.val_seeds)):
        for s in seeds:
            for start in range(0, per_world[split], JOB_IMAGES):
                idx = list(range(start, min(start + JOB_IMAGES, per_world[split])))
                todo = [i for i in idx
                        if not (out / "shards" / f"{split}_w{s}_{i:05d}.json").exists()]
                if todo:
                    jobs.append((world_dict, cfg_json, split, s, todo))
    total = (cfg.images_per_world * len(cfg.train_seeds)
             + cfg.val_images_per_world * len(cfg.val_seeds))
    remaining = sum(len(j[4]) for j in jobs)
    bar = tqdm(total=total, initial=total - remaining, desc="render", unit="img",
               disable=not progress)
    if jobs and backend == "ray":
        _render_ray(jobs, out, workers, address, bar)
    elif workers <= 1 or not jobs:
        for job in jobs:
            bar.update(_write(out, _render_job(job)))
    else:
        ctx = mp.get_context("spawn")
        with ctx.Pool(workers, maxtasksperchild=40) as pool:
            for rendered in pool.imap_unordered(_render_job, jobs):
                bar.update(_write(out, rendered))
    bar.close()
    return finalize(cfg, out, command)


def finalize(cfg: DetectionDatasetConfig, out: Path, command: str | None) -> dict:
    """Gather the shards into ``train.json``/``val.json`` and write the sidecar."""
    stats = {}
    for split in ("train", "val"):
        images, anns = [], []
        for shard in sorted((out / "shards").glob(f"{split}_*.json")):
            rec = json.loads(shard.read_text())
            image_id = len(images) + 1
            images.append({"id": image_id, "file_name": rec["file_name"],
                           "width": rec["width"], "height": rec["height"],
                           "world_seed": rec["world_seed"]})
            for a in rec["annotations"]:
                anns.append({**a, "id": len(anns) + 1, "image_id": image_id})
        write_coco(out / f"{split}.json", coco_dict(CLASSES, images, anns))
        stats[split] = {"images": len(images),
                        "annotations": sum(a["iscrowd"] == 0 for a in anns),
                        "ignored": sum(a["iscrowd"] == 1 for a in anns),
                        "per_class": {c: sum(a["category_id"] == i + 1 and a["iscrowd"] == 0
                                             for a in anns) for i, c in enumerate(CLASSES)}}
    h = hashlib.sha256()
    for split in ("train", "val"):
        h.update((out / f"{split}.json").read_bytes())
    world_files = sorted(Path(__file__).resolve().parents[2].glob("configs/worlds/*.yaml"))
    sidecar = {
        "kind": "vantage detection dataset", "command": command or " ".join(sys.argv),
        "config": cfg.model_dump(mode="json"), "code_version": _code_version(),
        "stats": stats, "annotations_sha256": h.hexdigest(),
        "inputs": {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in world_files},
    }
    write_text_atomic(out / "dataset.json", json.dumps(sidecar, indent=2))
    return sidecar


#: the fields ``vantage data detection`` has a flag for, each over the
#: ``--config`` file's value (or the default)
DATASET_FLAGS = ConfigFlags(DetectionDatasetConfig, overrides="the --config file's",
                            only=("images_per_world", "val_images_per_world", "seed"))


def setup(parser: argparse.ArgumentParser):
    parser.add_argument("what", choices=["detection"], help="which dataset")
    parser.add_argument("--out", default="data/detection",
                        help="dataset folder (default data/detection); a folder already "
                             "holding part of this dataset is finished, not started again")
    parser.add_argument("--config", default=None,
                        help="YAML DetectionDatasetConfig (configs/detection/*.yaml; default: "
                             "its defaults, four train worlds and two val worlds)")
    DATASET_FLAGS.add_to(parser)
    parser.add_argument("--workers", type=int, default=2,
                        help="render processes (default 2; 1: this process); with --backend "
                             "ray and no --address, the CPUs of the local Ray instance")
    parser.add_argument("--backend", choices=("local", "ray"), default="local",
                        help="local worker processes (default), or Ray tasks")
    parser.add_argument("--address", default=None,
                        help="Ray cluster address (--backend ray; default: a local Ray "
                             "instance); this checkout is shipped to the workers, and what "
                             "they render comes back here")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")

    def run(args) -> int:
        cfg = DATASET_FLAGS.build(args, file=args.config)
        if args.workers < 1:
            raise ValueError("--workers must be >= 1")
        result = build(cfg, args.out, workers=args.workers, progress=not args.no_progress,
                       command="vantage " + " ".join(sys.argv[1:]), backend=args.backend,
                       address=args.address)
        print(json.dumps(result["stats"]))
        return 0

    return run
