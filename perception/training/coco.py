"""COCO-format detection datasets: writing, validating, reading for training.

A dataset folder holds ``images/*.png`` and one ``<split>.json`` per split in
COCO's format (``bbox`` is ``[x, y, w, h]`` in pixels; category ids start at
1 in the order of ``classes``), plus ``dataset.json``, the sidecar naming the
command, config, seed, code version and input hashes that made it.

Vantage adds per-annotation fields COCO tools ignore: ``distance_m`` (camera
to target) and ``visible_fraction``, used for binned evaluation.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from vantage_shared.artifacts import write_text_atomic


class DatasetError(ValueError):
    """A dataset file is missing or not valid COCO."""


def coco_dict(classes: Sequence[str], images: list[dict], annotations: list[dict]) -> dict:
    return {
        "info": {"description": "Vantage detection dataset", "version": "1"},
        "categories": [{"id": i + 1, "name": c, "supercategory": "object"}
                       for i, c in enumerate(classes)],
        "images": images,
        "annotations": annotations,
    }


def write_coco(path: str | Path, data: dict) -> Path:
    validate_coco(data, str(path))
    return write_text_atomic(path, json.dumps(data))


def validate_coco(data: dict, source: str = "<coco>") -> None:
    """Check the structure COCO tools rely on; raise :class:`DatasetError`."""
    for key in ("images", "annotations", "categories"):
        if not isinstance(data.get(key), list):
            raise DatasetError(f"{source}: missing list {key!r}")
    cats = {c["id"] for c in data["categories"]}
    images = {}
    for im in data["images"]:
        for k in ("id", "file_name", "width", "height"):
            if k not in im:
                raise DatasetError(f"{source}: image {im.get('id')} lacks {k!r}")
        if im["id"] in images:
            raise DatasetError(f"{source}: duplicate image id {im['id']}")
        images[im["id"]] = im
    seen = set()
    for a in data["annotations"]:
        for k in ("id", "image_id", "category_id", "bbox", "area", "iscrowd"):
            if k not in a:
                raise DatasetError(f"{source}: annotation {a.get('id')} lacks {k!r}")
        if a["id"] in seen:
            raise DatasetError(f"{source}: duplicate annotation id {a['id']}")
        seen.add(a["id"])
        if a["image_id"] not in images:
            raise DatasetError(f"{source}: annotation {a['id']} names unknown image "
                               f"{a['image_id']}")
        if a["category_id"] not in cats:
            raise DatasetError(f"{source}: annotation {a['id']} has unknown category "
                               f"{a['category_id']}")
        x, y, w, h = a["bbox"]
        im = images[a["image_id"]]
        if not (w > 0 and h > 0 and x >= 0 and y >= 0 and x + w <= im["width"] + 1e-6
                and y + h <= im["height"] + 1e-6):
            raise DatasetError(f"{source}: annotation {a['id']} bbox {a['bbox']} outside "
                               f"its {im['width']}×{im['height']} image")


def load_coco(path: str | Path) -> dict:
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except OSError as err:
        raise DatasetError(f"{path}: cannot read ({err.strerror})") from None
    except json.JSONDecodeError as err:
        raise DatasetError(f"{path}: not JSON ({err.msg} at line {err.lineno})") from None
    validate_coco(data, str(path))
    return data


class CocoDetectionDataset:
    """Torch-style dataset over one COCO split: ``(image uint8 H×W×3, target)``
    with ``target = {"boxes": float32[N, 4] xyxy, "labels": int64[N] (1-based)}``.
    Images with no targets are kept (SSD learns background from them)."""

    def __init__(self, root: str | Path, split: str):
        self.root = Path(root)
        self.data = load_coco(self.root / f"{split}.json")
        self.classes = tuple(c["name"] for c in sorted(self.data["categories"],
                                                        key=lambda c: c["id"]))
        self.images = sorted(self.data["images"], key=lambda im: im["id"])
        self._anns: dict[int, list[dict]] = {im["id"]: [] for im in self.images}
        for a in self.data["annotations"]:
            self._anns[a["image_id"]].append(a)

    def __len__(self) -> int:
        return len(self.images)

    def annotations(self, index: int) -> list[dict]:
        return self._anns[self.images[index]["id"]]

    def load_image(self, index: int) -> np.ndarray:
        from PIL import Image

        path = self.root / "images" / self.images[index]["file_name"]
        try:
            with Image.open(path) as im:
                return np.asarray(im.convert("RGB"))
        except OSError as err:
            raise DatasetError(f"{path}: cannot read image ({err})") from None

    def target(self, index: int) -> dict[str, np.ndarray]:
        """The image's boxes (float32[N, 4] xyxy) and labels (int64[N], 1-based),
        and its ``iscrowd`` boxes apart as ``ignore`` (float32[K, 4]; their labels
        ``ignore_labels``): regions COCO evaluation neither rewards nor penalises,
        so training should not learn them as objects or as background (as
        torchvision's references drop them)."""
        def xyxy(anns):
            return np.array([[a["bbox"][0], a["bbox"][1], a["bbox"][0] + a["bbox"][2],
                              a["bbox"][1] + a["bbox"][3]] for a in anns],
                            dtype=np.float32).reshape(-1, 4)

        anns = self.annotations(index)
        kept = [a for a in anns if not a.get("iscrowd")]
        crowd = [a for a in anns if a.get("iscrowd")]
        return {"boxes": xyxy(kept),
                "labels": np.array([a["category_id"] for a in kept], dtype=np.int64),
                "ignore": xyxy(crowd),
                "ignore_labels": np.array([a["category_id"] for a in crowd], dtype=np.int64)}

    def __getitem__(self, index: int):
        return self.load_image(index), self.target(index)
