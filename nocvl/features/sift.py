"""OpenCV SIFT, optionally RootSIFT (Arandjelović & Zisserman 2012)."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np

from .base import LocalFeatures, resize_max, to_original_pixels


def root_sift(descriptors: np.ndarray, eps: float = 1e-8) -> np.ndarray:
    """L1-normalise, then square-root: Hellinger kernel as a dot product."""
    descriptors = descriptors / (np.abs(descriptors).sum(axis=1, keepdims=True) + eps)
    return np.sqrt(np.maximum(descriptors, 0)).astype(np.float32)


@dataclass(frozen=True)
class SiftConfig:
    max_keypoints: int = 2048  # plenty at the benchmarks' 640-1024 px; mutual NN cost grows with N²
    resize_max: int | None = 1600
    root: bool = True  # RootSIFT descriptors (unit L2 norm)
    contrast_threshold: float = 0.02
    edge_threshold: float = 10.0
    n_octave_layers: int = 3


class SiftExtractor:
    grayscale = True

    def __init__(self, **options: Any):
        self.config = SiftConfig(**options)
        self._sift = cv2.SIFT_create(
            nfeatures=self.config.max_keypoints,
            nOctaveLayers=self.config.n_octave_layers,
            contrastThreshold=self.config.contrast_threshold,
            edgeThreshold=self.config.edge_threshold,
        )

    def identity(self) -> dict[str, Any]:
        return {"name": "sift", "opencv": cv2.__version__, **asdict(self.config)}

    def extract(self, images: list[np.ndarray]) -> list[LocalFeatures]:
        return [self._extract_one(image) for image in images]

    def _extract_one(self, image: np.ndarray) -> LocalFeatures:
        small, scale = resize_max(image, self.config.resize_max)
        keypoints, descriptors = self._sift.detectAndCompute(small, None)
        if descriptors is None or not keypoints:
            return LocalFeatures(
                np.zeros((0, 2), np.float32), np.zeros((0, 128), np.float32),
                np.zeros(0, np.float32), (image.shape[1], image.shape[0]),
                {"scales": np.zeros(0, np.float32), "oris": np.zeros(0, np.float32)},
            )
        # OpenCV may return more than nfeatures when responses tie: keep the strongest.
        responses = np.array([k.response for k in keypoints], np.float32)
        order = np.argsort(-responses, kind="stable")[: self.config.max_keypoints]
        xy = np.array([keypoints[i].pt for i in order], np.float32)
        descriptors = descriptors[order].astype(np.float32)
        if self.config.root:
            descriptors = root_sift(descriptors)
        else:
            descriptors /= np.linalg.norm(descriptors, axis=1, keepdims=True) + 1e-8
        return LocalFeatures(
            keypoints=to_original_pixels(xy, scale),
            descriptors=descriptors,
            scores=responses[order],
            image_size=(image.shape[1], image.shape[0]),
            extras={
                "scales": np.array([keypoints[i].size / scale for i in order], np.float32),
                "oris": np.deg2rad(np.array([keypoints[i].angle for i in order], np.float32)),
            },
        )
