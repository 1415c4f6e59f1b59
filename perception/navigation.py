"""Navigation policies: the paper's proposal network and its baselines.

Every policy maps the current image to a proposal ``(rotation_rad,
translation_m)`` — rotate around the target (+ clockwise seen from above) and
move along the line of sight (− approach):

* ``proposed`` — torchvision ResNet-18, input 420×240×3, two sigmoid outputs
  regressing the labels normalised to (0, 1) (MSE, Adam lr 1e-3, as the paper);
* ``classification`` — ResNet-18 choosing one of nine discrete moves (rotate
  left / none / right × approach / none / retreat, fixed steps), trained on the
  same labels quantised (after Passalis & Tefas 2020);
* ``random`` — a uniformly random proposal over the same range;
* ``static`` — no move.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torchvision.models import resnet18

from .viewpoints import LabelNormalizer

IMAGE_MEAN = (0.485, 0.456, 0.406)
IMAGE_STD = (0.229, 0.224, 0.225)


class _ResNet18(nn.Module):
    """torchvision ResNet-18 from scratch, taking the camera's 420×240 image.

    ``internal_hw`` (optional): the network resizes its input to this size
    first (bilinear, antialiased) — the paper's interface at a fraction of the
    convolutions' cost (120×210: a quarter). Saved in the checkpoint's metadata."""

    def __init__(self, n_out: int, internal_hw: tuple[int, int] | None = None):
        super().__init__()
        self.internal_hw = tuple(internal_hw) if internal_hw else None
        self.body = resnet18(weights=None, num_classes=n_out)

    def prepare(self, x: torch.Tensor) -> torch.Tensor:
        """Normalised full-size batch → the body's input size."""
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

    def __init__(self, internal_hw: tuple[int, int] | None = None):
        super().__init__(2, internal_hw)

    def head(self, logits: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(logits)


class MoveClassifier(_ResNet18):
    """ResNet-18 → logits over the nine discrete moves of :class:`DiscreteMoves`."""

    def __init__(self, n_moves: int = 9, internal_hw: tuple[int, int] | None = None):
        super().__init__(n_moves, internal_hw)


@dataclass(frozen=True)
class DiscreteMoves:
    """The classification baseline's action set: rotation in {-s, 0, +s} ×
    translation in {-t, 0, +t}; class ``3 * i_rot + i_trans``."""

    rotation_step_rad: float = math.radians(30.0)
    translation_step_m: float = 10.0
    rotation_deadband_rad: float = math.radians(10.0)
    translation_deadband_m: float = 3.0

    def move(self, cls: int) -> tuple[float, float]:
        if not (0 <= cls < 9):
            raise ValueError(f"move class must be in [0, 9), got {cls}")
        i_rot, i_trans = divmod(int(cls), 3)
        return ((i_rot - 1) * self.rotation_step_rad, (i_trans - 1) * self.translation_step_m)

    def quantise(self, rotation_rad, translation_m) -> np.ndarray:
        r = np.asarray(rotation_rad)
        t = np.asarray(translation_m)
        i_rot = np.where(r > self.rotation_deadband_rad, 2,
                         np.where(r < -self.rotation_deadband_rad, 0, 1))
        i_trans = np.where(t > self.translation_deadband_m, 2,
                           np.where(t < -self.translation_deadband_m, 0, 1))
        return (3 * i_rot + i_trans).astype(np.int64)

    def to_dict(self) -> dict:
        return dict(self.__dict__)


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
