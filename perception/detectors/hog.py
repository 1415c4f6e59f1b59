"""``hog-person``: OpenCV's built-in HOG + linear-SVM people detector.

A true off-the-shelf detector (Dalal & Triggs; the SVM ships inside OpenCV),
so the active-perception method can be shown on a detector we did not train.
Its SVM margins are mapped to (0, 1) with a logistic ``1 / (1 + exp(-(m - m0) / s))``;
attach a fitted calibration (perception.detectors.calibration) to make them probabilities.

HOG's window is 64×128 px, so persons shorter than ~120 px are missed; the
image is upscaled by ``upscale`` first (2× by default: persons from ~60 px).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from perception.detectors.registry import Detection, Detector, register, validate_image


@register("hog-person")
class HOGPersonDetector(Detector):
    classes = ("person",)

    def __init__(self, upscale: float = 2.0, hit_threshold: float = 0.0,
                 margin_offset: float = 0.5, margin_scale: float = 0.5,
                 nms_thresh: float = 0.45):
        import cv2

        if not (1.0 <= upscale <= 4.0):
            raise ValueError(f"upscale must be in [1, 4], got {upscale}")
        if margin_scale <= 0:
            raise ValueError(f"margin_scale must be > 0, got {margin_scale}")
        self._cv2 = cv2
        self.hog = cv2.HOGDescriptor()
        self.hog.setSVMDetector(cv2.HOGDescriptor_getDefaultPeopleDetector())
        self.upscale = upscale
        self.hit_threshold = hit_threshold
        self.m0, self.ms = margin_offset, margin_scale
        self.nms_thresh = nms_thresh

    def detect_batch(self, images: Sequence[np.ndarray]) -> list[list[Detection]]:
        return [self._detect_one(im) for im in images]

    def _detect_one(self, image: np.ndarray) -> list[Detection]:
        cv2 = self._cv2
        validate_image(image)
        h, w = image.shape[:2]
        gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        if self.upscale != 1.0:
            gray = cv2.resize(gray, None, fx=self.upscale, fy=self.upscale,
                              interpolation=cv2.INTER_LINEAR)
        rects, weights = self.hog.detectMultiScale(gray, hitThreshold=self.hit_threshold,
                                                   winStride=(8, 8), padding=(8, 8), scale=1.05)
        if len(rects) == 0:
            return []
        boxes = np.asarray(rects, dtype=np.float64) / self.upscale
        margins = np.asarray(weights, dtype=np.float64).reshape(-1)
        scores = 1.0 / (1.0 + np.exp(-(margins - self.m0) / self.ms))
        keep = cv2.dnn.NMSBoxes(boxes.tolist(), scores.tolist(), 0.0, self.nms_thresh)
        dets = []
        for i in np.asarray(keep).reshape(-1):
            x, y, bw, bh = boxes[i]
            box = (max(0.0, x), max(0.0, y), min(float(w), x + bw), min(float(h), y + bh))
            dets.append(Detection("person", float(scores[i]), box))
        return self.calibrated(dets)
