"""The shipped models, found in a models folder, with a clear message when one
is missing (which command makes it)."""

from __future__ import annotations

from pathlib import Path

from .link import CompanionError

DETECTOR_FILE = "ssd_vgg.pt"
NAV_FILES = {"proposed": "nav_proposed.pt", "classification": "nav_classification.pt"}
MAKE_DETECTOR = "make models  (vantage data detection, then vantage train detector)"
MAKE_NAV = ("make nav-models  (vantage manifold build --config configs/manifold/train.yaml, "
            "then vantage train nav --model {model})")


class ModelMissing(CompanionError):
    def __init__(self, path: Path, how: str):
        self.path = Path(path)
        self.how = how
        super().__init__(f"{path} is missing; make it with: {how}")


def load_detector(models_dir: str | Path, threads: int | None = None):
    """The shipped detector; ``threads`` sets torch's CPU threads (the navigation
    network, in this process too, uses the same setting)."""
    from perception.detection import create

    path = Path(models_dir) / DETECTOR_FILE
    if not path.exists():
        raise ModelMissing(path, MAKE_DETECTOR)
    return create("ssd-vgg", checkpoint=str(path), threads=threads)


def load_policy(models_dir: str | Path, name: str, seed: int = 0):
    """``proposed`` / ``classification`` from their checkpoints; ``random`` /
    ``static`` / ``approach`` need no file of their own (``random`` and ``approach``
    use the proposed network's label range when it is there, as the teleport
    evaluation does)."""
    from perception.navigation import BASELINES, baseline_policy
    from perception.train_nav import load_normalizer

    if name in BASELINES:
        return baseline_policy(name, load_normalizer(Path(models_dir) / NAV_FILES["proposed"]),
                               seed)
    if name not in NAV_FILES:
        raise ValueError(f"unknown policy {name!r}; known: {', '.join(BASELINES)}, "
                         f"{', '.join(NAV_FILES)}")
    path = Path(models_dir) / NAV_FILES[name]
    if not path.exists():
        raise ModelMissing(path, MAKE_NAV.format(model=name))
    from perception.train_nav import load_policy as load

    return load(path)
