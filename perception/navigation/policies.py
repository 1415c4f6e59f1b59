"""Navigation policies: the paper's proposal network and its baselines.

Every policy maps the current image to a proposal ``(rotation_rad,
translation_m)`` — rotate around the target (+ clockwise seen from above) and
move along the line of sight (− approach):

* ``proposed`` — torchvision ResNet-18, input 420×240×3, two sigmoid outputs
  regressing the labels normalised to (0, 1) (MSE, Adam lr 1e-3, as the paper);
* ``classification`` — ResNet-18 choosing one of nine discrete moves (rotate
  left / none / right × approach / none / retreat, steps fitted to the training
  labels), trained on the same labels quantised (after Passalis & Tefas 2020);
* ``random`` — a uniformly random proposal over the same range;
* ``static`` — no move;
* ``approach`` — not in the paper: fly straight at the target as far as the
  range allows (the path stops at its minimum radius). No network: a reference
  for what the learned proposals add over "get closer".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torchvision.models import resnet18

from perception.navigation.viewpoints import LabelNormalizer

IMAGE_MEAN = (0.485, 0.456, 0.406)
IMAGE_STD = (0.229, 0.224, 0.225)


class _ResNet18(nn.Module):
    """torchvision ResNet-18 from scratch, taking the camera's 420×240 image.

    ``internal_hw`` (optional): the network resizes its input to this size
    first (bilinear, antialiased) — the paper's interface at a fraction of the
    convolutions' cost (120×210: a quarter). ``crop_hw`` (optional): the centre
    window of this size is cut out of the input before that — the camera is
    aimed at the target, so the window holds the target at a finer scale than
    the whole frame resized (and a horizontal flip of the window is the window of
    the flipped frame). Both are saved in the checkpoint's metadata."""

    def __init__(self, n_out: int, internal_hw: tuple[int, int] | None = None,
                 crop_hw: tuple[int, int] | None = None):
        super().__init__()
        self.internal_hw = tuple(internal_hw) if internal_hw else None
        self.crop_hw = tuple(crop_hw) if crop_hw else None
        self.body = resnet18(weights=None, num_classes=n_out)

    def prepare(self, x: torch.Tensor) -> torch.Tensor:
        """Normalised full-size batch → the body's input (centre window, then size)."""
        if self.crop_hw is not None:
            (h, w), (ch, cw) = x.shape[-2:], self.crop_hw
            if ch > h or cw > w:
                raise ValueError(f"crop {ch}x{cw} is larger than the {h}x{w} image")
            top, left = (h - ch) // 2, (w - cw) // 2
            x = x[..., top:top + ch, left:left + cw]
        if self.internal_hw is None or tuple(x.shape[-2:]) == self.internal_hw:
            return x
        return nn.functional.interpolate(x, size=self.internal_hw, mode="bilinear",
                                         antialias=True, align_corners=False)

    def head(self, logits: torch.Tensor) -> torch.Tensor:
        return logits

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.body(self.prepare(x)))


class ProposalNet(_ResNet18):
    """ResNet-18 → 2 sigmoid outputs (normalised rotation, translation)."""

    def __init__(self, internal_hw: tuple[int, int] | None = None,
                 crop_hw: tuple[int, int] | None = None):
        super().__init__(2, internal_hw, crop_hw)

    def head(self, logits: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(logits)


class MoveClassifier(_ResNet18):
    """ResNet-18 → logits over the nine discrete moves of :class:`DiscreteMoves`."""

    def __init__(self, n_moves: int = 9, internal_hw: tuple[int, int] | None = None,
                 crop_hw: tuple[int, int] | None = None):
        super().__init__(n_moves, internal_hw, crop_hw)


@dataclass(frozen=True)
class DiscreteMoves:
    """The classification baseline's action set: rotation in {-s, 0, +s} ×
    translation in {-a (approach), 0, +b (retreat)}; class ``3 * i_rot + i_trans``.

    Each axis is quantised to its nearest level (a deadband is half its step),
    except that only a "stay" label becomes "stay" (:meth:`quantise`).
    :meth:`fit` chooses the steps from the training labels; the defaults are
    for tests and hand use only."""

    rotation_step_rad: float = math.radians(30.0)
    approach_step_m: float = 10.0
    retreat_step_m: float = 10.0

    @classmethod
    def fit(cls, rotation_rad, translation_m) -> DiscreteMoves:
        """The steps that quantise these labels with the least squared error
        (a three-level Lloyd–Max quantiser whose middle level is "no move"),
        fitted per side: rotation on ``|rotation|`` (a horizontal flip mirrors
        it, so left and right share a step), approach and retreat apart (labels
        approach far more often, and farther). A side without labels keeps its
        default step."""
        r = np.abs(np.asarray(rotation_rad, float))
        t = np.asarray(translation_m, float)
        d = cls()
        return cls(rotation_step_rad=_lloyd_max_step(r, d.rotation_step_rad),
                   approach_step_m=_lloyd_max_step(-t[t < 0], d.approach_step_m),
                   retreat_step_m=_lloyd_max_step(t[t > 0], d.retreat_step_m))

    def move(self, cls: int) -> tuple[float, float]:
        if not (0 <= cls < 9):
            raise ValueError(f"move class must be in [0, 9), got {cls}")
        i_rot, i_trans = divmod(int(cls), 3)
        trans = (-self.approach_step_m, 0.0, self.retreat_step_m)[i_trans]
        return ((i_rot - 1) * self.rotation_step_rad, trans)

    def quantise(self, rotation_rad, translation_m) -> np.ndarray:
        """Labels → classes. "Stay" is kept for the labels that say stay (the
        view is already above threshold): a small move that falls in both
        deadbands goes to the single-axis move it is nearer to, relative to
        that move's step — a triggered pipeline has already decided to move."""
        r = np.asarray(rotation_rad, float)
        t = np.asarray(translation_m, float)
        dr = self.rotation_step_rad / 2
        i_rot = np.where(r > dr, 2, np.where(r < -dr, 0, 1))
        i_trans = np.where(t > self.retreat_step_m / 2, 2,
                           np.where(t < -self.approach_step_m / 2, 0, 1))
        small = (i_rot == 1) & (i_trans == 1) & ((r != 0) | (t != 0))
        rot_share = np.abs(r) / self.rotation_step_rad
        trans_share = np.where(t < 0, -t / self.approach_step_m, t / self.retreat_step_m)
        by_rot = small & (rot_share >= trans_share)
        by_trans = small & ~by_rot
        i_rot = np.where(by_rot, np.where(r > 0, 2, 0), i_rot)
        i_trans = np.where(by_trans, np.where(t > 0, 2, 0), i_trans)
        return (3 * i_rot + i_trans).astype(np.int64)

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def _lloyd_max_step(z: np.ndarray, default: float) -> float:
    """The step ``s`` minimising ``sum(min(z, |z - s|)^2)`` over magnitudes
    ``z >= 0``: every split of the sorted ``z`` into "no move" below and ``s``
    (their mean) above is tried, exactly, with cumulative sums."""
    z = np.sort(np.asarray(z, float))
    z = z[z > 0]  # zeros cost nothing at either level
    if z.size == 0:
        return float(default)
    n = z.size
    c1 = np.concatenate([[0.0], np.cumsum(z)])
    c2 = np.concatenate([[0.0], np.cumsum(z * z)])
    k = np.arange(n)  # the k smallest go to 0, the rest to their mean
    above = n - k
    mean = (c1[n] - c1[k]) / above
    cost = c2[k] + (c2[n] - c2[k]) - above * mean ** 2
    return float(mean[int(np.argmin(cost))])


def to_tensor(images: Sequence[np.ndarray]) -> torch.Tensor:
    """``N × H×W×3 uint8`` RGB → normalised ``float32[N, 3, H, W]``."""
    for im in images:
        if not (isinstance(im, np.ndarray) and im.ndim == 3 and im.shape[2] == 3
                and im.dtype == np.uint8):
            raise ValueError("images must be H×W×3 uint8 RGB arrays")
    x = torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float() / 255.0
    mean = torch.tensor(IMAGE_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGE_STD).view(1, 3, 1, 1)
    return (x - mean) / std


class Policy:
    name = "policy"
    #: what the policy's network learnt (train nav's "manifold" record: the
    #: manifold's command, config and its detector's file sha256s); None for a
    #: policy without a network or one trained before the record existed
    manifold: dict | None = None

    def propose(self, image: np.ndarray) -> tuple[float, float]:
        raise NotImplementedError


class StaticPolicy(Policy):
    name = "static"

    def propose(self, image):
        return (0.0, 0.0)


class RandomPolicy(Policy):
    """Uniform over ``[-max_rotation, +max_rotation] × [-max_translation, +max_translation]``."""

    name = "random"

    def __init__(self, normalizer: LabelNormalizer, seed: int = 0):
        self.n = normalizer
        self.reseed(seed)

    def reseed(self, seed: int) -> None:
        """Start the draws again from ``seed`` (a mission's perceive step sets one per
        run, so each run's proposal depends on its seed, not on the runs before it)."""
        self.rng = np.random.default_rng(seed)

    def propose(self, image):
        return (float(self.rng.uniform(-1, 1) * self.n.max_rotation_rad),
                float(self.rng.uniform(-1, 1) * self.n.max_translation_m))


class ApproachPolicy(Policy):
    """The longest approach in the label range, no rotation."""

    name = "approach"

    def __init__(self, normalizer: LabelNormalizer):
        self.n = normalizer

    def propose(self, image):
        return (0.0, -float(self.n.max_translation_m))


#: the policies that need no trained network
BASELINES = ("static", "random", "approach")


def baseline_policy(name: str, normalizer: LabelNormalizer, seed: int = 0) -> Policy:
    """``static``, ``random`` or ``approach``; ``normalizer`` is the proposed
    network's label range (the random draws and the approach use it)."""
    if name == "static":
        return StaticPolicy()
    if name == "random":
        return RandomPolicy(normalizer, seed)
    if name == "approach":
        return ApproachPolicy(normalizer)
    raise ValueError(f"unknown baseline {name!r}; known: {', '.join(BASELINES)}")


class ProposalPolicy(Policy):
    name = "proposed"

    def __init__(self, net: ProposalNet, normalizer: LabelNormalizer, device: str = "cpu"):
        self.net = net.eval().to(device)
        self.n = normalizer
        self.device = device

    @torch.inference_mode()
    def propose(self, image):
        y = self.net(to_tensor([image]).to(self.device))[0].cpu().numpy()
        r, t = self.n.decode(y)
        return (float(r), float(t))


class ClassificationPolicy(Policy):
    name = "classification"

    def __init__(self, net: MoveClassifier, moves: DiscreteMoves, device: str = "cpu"):
        self.net = net.eval().to(device)
        self.moves = moves
        self.device = device

    @torch.inference_mode()
    def propose(self, image):
        logits = self.net(to_tensor([image]).to(self.device))[0]
        return self.moves.move(int(torch.argmax(logits)))
