"""Navigation checkpoints read back for flight and evaluation: a policy from
its file, its label range, and whether it learnt the manifold of the detector
it is about to be flown with. Written by :mod:`perception.training.train_nav`.
"""

from __future__ import annotations

from pathlib import Path

from perception.navigation.viewpoints import LabelNormalizer
from vantage_shared.artifacts import UnreadableFile, error_line, file_sha256, load_torch_file

#: the ``format`` field of every navigation checkpoint
NAV_FORMAT = "vantage-nav/1"


def load_normalizer(path: str | Path | None) -> LabelNormalizer:
    """The label range saved in a navigation checkpoint; the default range when
    there is no file."""
    if path is None or not Path(path).exists():
        return LabelNormalizer()
    from perception.detectors.registry import DetectorError

    try:
        blob = load_torch_file(path)
    except UnreadableFile as err:
        raise DetectorError(f"{path}: not a readable navigation checkpoint ({err})") from None
    try:
        return LabelNormalizer(**blob["normalizer"])
    except Exception as err:
        raise DetectorError(f"{path}: no label range readable from this navigation "
                            f"checkpoint ({type(err).__name__}: {error_line(err)})") from None


def load_policy(path: str | Path, device: str = "cpu"):
    """A :class:`~perception.navigation.policies.Policy` from a nav checkpoint."""
    from perception.detectors.registry import DetectorError
    from perception.navigation.policies import (
        ClassificationPolicy,
        DiscreteMoves,
        MoveClassifier,
        ProposalNet,
        ProposalPolicy,
    )

    path = Path(path)
    try:
        blob = load_torch_file(path)
    except UnreadableFile as err:
        raise DetectorError(f"{path}: not a readable navigation checkpoint ({err})") from None
    if not isinstance(blob, dict) or blob.get("format") != NAV_FORMAT:
        raise DetectorError(f"{path}: not a navigation checkpoint (expected {NAV_FORMAT})")
    state = {k: v.float() if v.is_floating_point() else v for k, v in blob["state_dict"].items()}
    hw, crop = blob.get("internal_hw"), blob.get("crop_hw")
    if blob["model"] == "proposed":
        net = ProposalNet(hw, crop)
        net.load_state_dict(state)
        policy = ProposalPolicy(net, LabelNormalizer(**blob["normalizer"]), device)
    else:
        try:
            moves = DiscreteMoves(**blob["moves"])
        except TypeError:
            raise DetectorError(f"{path}: its move set ({', '.join(sorted(blob['moves']))}) "
                                "is from an earlier Vantage; retrain it (vantage train nav "
                                "--model classification)") from None
        net = MoveClassifier(internal_hw=hw, crop_hw=crop)
        net.load_state_dict(state)
        policy = ClassificationPolicy(net, moves, device)
    policy.manifold = blob.get("manifold")
    return policy


def other_detector(policy, name: str, path: str | Path | None) -> str | None:
    """Why ``policy``'s network may not suit detector ``name`` built from
    ``path``: it learnt the confidence manifold of a detector made of other
    files (train nav's record of the manifold's detector.json, compared by
    sha256, so a copied or moved file still matches). None where they match or
    the network has no record (networks trained before train nav kept one)."""
    from perception.detectors.registry import source_files

    learnt = (getattr(policy, "manifold", None) or {}).get("detector_files")
    if not learnt:
        return None
    files = {p: file_sha256(p) for p in source_files(name, path) if p.is_file()}
    if sorted(learnt.values()) == sorted(files.values()):
        return None
    then = ", ".join(f"{p} sha256 {h[:8]}" for p, h in learnt.items())
    now = ", ".join(f"{p} sha256 {h[:8]}" for p, h in files.items()) or "no file"
    return (f"the {policy.name} network learnt the confidence manifold of another detector "
            f"({then}), not of {name} ({now}); its proposals may not raise this detector's "
            "confidence: build the manifold with this detector and train nav again "
            "(make nav-models)")
