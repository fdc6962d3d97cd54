"""Photometric effects: what a real camera adds to the rendered radiance.

Per sequence an exposure gain and white balance, a slow exposure drift over the sequence,
vignetting, a slight lens blur and sensor noise (``photometric=True`` in the settings). Each
sequence's response and each frame's noise come from their own seeded generators, so the effects
are deterministic too; they change colours only, never depth or poses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Photometric:
    """Per-sequence camera response: exposure gain and white balance, a slow exposure drift,
    vignetting strength, lens blur and sensor noise level."""

    gain: float
    white_balance: tuple[float, float, float]
    drift: float
    drift_phase: float
    vignetting: float
    blur_sigma: float
    noise_sigma: float

    @staticmethod
    def draw(rng: np.random.Generator) -> Photometric:
        return Photometric(
            gain=float(rng.uniform(0.8, 1.2)),
            white_balance=tuple(float(x) for x in np.clip(1 + rng.normal(0, 0.05, 3), 0.85, 1.15)),
            drift=float(rng.uniform(0.0, 0.08)),
            drift_phase=float(rng.uniform(0, 2 * math.pi)),
            vignetting=float(rng.uniform(0.1, 0.35)),
            blur_sigma=float(rng.uniform(0.3, 0.7)),
            noise_sigma=float(rng.uniform(0.004, 0.012)),
        )

    def apply(self, rgb: np.ndarray, frame: int, frames: int, rng: np.random.Generator) -> np.ndarray:
        height, width = rgb.shape[:2]
        gain = self.gain * (1 + self.drift * math.sin(2 * math.pi * frame / max(frames, 1) + self.drift_phase))
        y, x = np.mgrid[0:height, 0:width]
        half_w, half_h = (width - 1) / 2, (height - 1) / 2
        radius2 = ((x - half_w) ** 2 + (y - half_h) ** 2) / (half_w**2 + half_h**2)  # 1 in the corners
        image = rgb * (gain * np.array(self.white_balance))[None, None] * (1 - self.vignetting * radius2)[..., None]
        image = cv2.GaussianBlur(image.astype(np.float32), (0, 0), self.blur_sigma)
        return image + rng.normal(0, self.noise_sigma, image.shape)
