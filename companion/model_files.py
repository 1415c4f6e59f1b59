"""The shipped models, found in a models folder, with a clear message when one
is missing (which command makes it)."""

from __future__ import annotations

from pathlib import Path

from companion.link import CompanionError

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


def detector_source(models_dir: str | Path, name: str,
                    path: str | Path | None) -> Path | None:
    """The file detector ``name`` is built from: ``path`` where given, else the
    models folder's ``ssd_vgg.pt`` for ``ssd-vgg`` (None for ``hog-person``)."""
    if path is not None:
        return Path(path)
    return Path(models_dir) / DETECTOR_FILE if name == "ssd-vgg" else None


def load_detector(models_dir: str | Path, threads: int | None = None, name: str = "ssd-vgg",
                  path: str | Path | None = None):
    """The shipped detector, or detector ``name`` from its own file ``path``
    (perception.detectors.registry.from_file: an ``onnx`` adapter YAML, another ``ssd-vgg``
    checkpoint; ``hog-person`` takes none). ``threads`` sets its CPU threads (the
    navigation network, in this process too, uses the same setting)."""
    from perception.detectors.registry import from_file

    source = detector_source(models_dir, name, path)
    if path is None and source is not None and not source.exists():
        raise ModelMissing(source, MAKE_DETECTOR)
    return from_file(name, source, threads=threads)


def check_labels(detector, labels) -> None:
    """Refuse, before flying, a label the detector does not detect: its
    confidence would stay unknown and active perception never start."""
    missing = sorted(set(labels) - set(detector.classes))
    if missing:
        raise CompanionError(f"{detector.name} does not detect {', '.join(map(repr, missing))}; "
                             f"it detects {', '.join(detector.classes)}")


def load_policy(models_dir: str | Path, name: str, seed: int = 0):
    """``proposed`` / ``classification`` from their checkpoints; ``random`` /
    ``static`` / ``approach`` need no file of their own (``random`` and ``approach``
    use the proposed network's label range when it is there, as the teleport
    evaluation does)."""
    from perception.navigation.policies import BASELINES, baseline_policy
    from perception.navigation.policy_files import load_normalizer

    if name in BASELINES:
        return baseline_policy(name, load_normalizer(Path(models_dir) / NAV_FILES["proposed"]),
                               seed)
    if name not in NAV_FILES:
        raise ValueError(f"unknown policy {name!r}; known: {', '.join(BASELINES)}, "
                         f"{', '.join(NAV_FILES)}")
    path = Path(models_dir) / NAV_FILES[name]
    if not path.exists():
        raise ModelMissing(path, MAKE_NAV.format(model=name))
    from perception.navigation.policy_files import load_policy as load

    return load(path)
