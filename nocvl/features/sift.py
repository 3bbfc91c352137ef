"""SIFT, optionally RootSIFT (Arandjelović & Zisserman 2012): OpenCV's (``sift``) and
COLMAP's through pycolmap (``sift-colmap``, hloc's SIFT).

Where the time goes (docs/performance.md): the detector is about 98 % of an image's
extraction; the rest is turning keypoint objects into arrays. OpenCV always upsamples the
image by 2 before its first octave; COLMAP's ``first_octave 0`` starts at the image's own
resolution, a pyramid 4× smaller, and its peak threshold keeps about half the keypoints,
so ``sift-colmap`` extracts about 1.5× faster and its pairs cost about 4× less to match.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from numbers import Integral, Real
from typing import Any

import cv2
import numpy as np

from ..errors import ConfigError
from ..io.colmap import quiet_colmap
from ..options import from_options
from .base import LocalFeatures, resize_max, to_original_pixels


def no_features(image_size: tuple[int, int]) -> LocalFeatures:
    """An image where SIFT finds nothing: empty arrays of the usual shapes."""
    empty = np.zeros(0, np.float32)
    return LocalFeatures(
        np.zeros((0, 2), np.float32), np.zeros((0, 128), np.float32), empty, image_size,
        {"scales": empty, "oris": empty},
    )  # fmt: skip


class _ImageByImage:
    """SIFT extracts one image at a time, grayscale."""

    grayscale = True

    def extract(self, images: list[np.ndarray]) -> list[LocalFeatures]:
        return [self._extract_one(image) for image in images]

    def _extract_one(self, image: np.ndarray) -> LocalFeatures:
        raise NotImplementedError


def root_sift(descriptors: np.ndarray, eps: float = 1e-8) -> np.ndarray:
    """L1-normalise, then square-root: Hellinger kernel as a dot product.

    descriptors (N, D) non-negative → (N, D) float32 with unit L2 norm, in a new array."""
    out = np.array(descriptors, dtype=np.float32)  # one copy; the rest happens in place
    out /= np.abs(out).sum(axis=1, keepdims=True) + np.float32(eps)
    return np.sqrt(np.maximum(out, 0, out=out), out=out)


def _check(config: Any, option: str, kind: type, minimum: float, valid: str, optional: bool = False) -> None:
    """One ConfigError naming the option of ``config`` and its valid range (bools are not
    numbers here)."""
    value = getattr(config, option)
    if optional and value is None:
        return
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not isinstance(value, kind)
        or value < minimum
    ):
        example = type(config).__dataclass_fields__[option].default
        raise ConfigError(
            f"{config.name}: {option} must be {valid}, not {value!r}; "
            f"pass e.g. --feature-opt {option}={example}"
        )


def _check_common(config: Any) -> None:
    _check(config, "max_keypoints", Integral, 1, "a whole number ≥ 1")
    _check(config, "resize_max", Integral, 1, "a whole number of pixels ≥ 1, or null", optional=True)
    # Lowe's edge ratio r and 1/r reject the same keypoints, so r < 1 adds nothing.
    _check(config, "edge_threshold", Real, 1, "a number ≥ 1")
    if not isinstance(config.root, bool):
        raise ConfigError(f"{config.name}: root must be true or false, not {config.root!r}")


@dataclass(frozen=True)
class SiftConfig:
    max_keypoints: int = 2048  # plenty at the benchmarks' 640-1024 px; mutual NN cost grows with N²
    resize_max: int | None = 1600
    root: bool = True  # RootSIFT descriptors (unit L2 norm)
    contrast_threshold: float = 0.02
    edge_threshold: float = 10.0
    n_octave_layers: int = 3
    name = "sift"

    def __post_init__(self) -> None:
        _check_common(self)
        _check(self, "contrast_threshold", Real, 0, "a number ≥ 0")
        _check(self, "n_octave_layers", Integral, 1, "a whole number ≥ 1")


class SiftExtractor(_ImageByImage):
    def __init__(self, **options: Any):
        self.config = from_options(SiftConfig, options, "--feature-opt of sift")
        self._sift = cv2.SIFT_create(  # type: ignore[attr-defined]  # opencv's stubs lack SIFT_create
            nfeatures=self.config.max_keypoints,
            nOctaveLayers=self.config.n_octave_layers,
            contrastThreshold=self.config.contrast_threshold,
            edgeThreshold=self.config.edge_threshold,
        )

    def identity(self) -> dict[str, Any]:
        return {"name": "sift", "opencv": cv2.__version__, **asdict(self.config)}

    def _extract_one(self, image: np.ndarray) -> LocalFeatures:
        """image (H, W) uint8 → at most ``max_keypoints`` features, strongest first."""
        small, scale = resize_max(image, self.config.resize_max)
        keypoints, descriptors = self._sift.detectAndCompute(small, None)
        image_size = (image.shape[1], image.shape[0])
        if descriptors is None or not keypoints:
            return no_features(image_size)
        count = len(keypoints)
        responses = np.fromiter((k.response for k in keypoints), np.float32, count)
        # OpenCV may return more than nfeatures when responses tie: keep the strongest.
        order = np.argsort(-responses, kind="stable")[: self.config.max_keypoints]
        xy = cv2.KeyPoint_convert(keypoints)[order]  # type: ignore[attr-defined]  # opencv's stubs lack it; (N, 2) float32
        sizes = np.fromiter((k.size for k in keypoints), np.float64, count)[order] / scale
        angles = np.fromiter((k.angle for k in keypoints), np.float32, count)[order]
        descriptors = descriptors[order]  # (N, 128) float32, a fresh array
        if self.config.root:
            descriptors = root_sift(descriptors)
        else:
            descriptors /= np.linalg.norm(descriptors, axis=1, keepdims=True) + np.float32(1e-8)
        return LocalFeatures(
            keypoints=to_original_pixels(xy, scale),
            descriptors=descriptors,
            scores=responses[order],
            image_size=image_size,
            extras={"scales": sizes.astype(np.float32), "oris": np.deg2rad(angles)},
        )


@dataclass(frozen=True)
class ColmapSiftConfig:
    """hloc's SIFT settings (``first_octave 0``, ``peak_threshold 0.01``), which it runs
    through pycolmap too."""

    max_keypoints: int = 2048  # the finest scales beyond it are dropped
    resize_max: int | None = 1600
    root: bool = True  # RootSIFT (COLMAP's L1_ROOT normalisation), else L2-normalised SIFT
    peak_threshold: float = 0.01  # COLMAP's DoG threshold; its own default is 0.02 / 3
    edge_threshold: float = 10.0
    first_octave: int = 0  # -1 upsamples by 2 first, as OpenCV does: 4× the pyramid
    name = "sift-colmap"

    def __post_init__(self) -> None:
        _check_common(self)
        _check(self, "peak_threshold", Real, 0, "a number ≥ 0")
        _check(self, "first_octave", Integral, -1, "a whole number ≥ -1")


class ColmapSiftExtractor(_ImageByImage):
    """COLMAP's SIFT on the CPU, one thread per extractor (it holds the GIL while it runs).

    Its descriptors come quantised to bytes (value / 512 of a unit vector), kept as float32
    rows; its keypoints sit at COLMAP's pixel convention (top-left corner at 0) and are
    moved to nocvl's (centre of the top-left pixel at 0). COLMAP gives no detector score,
    so ``scores`` holds each keypoint's scale, coarsest first, as COLMAP's own cap ranks them."""

    def __init__(self, **options: Any):
        import pycolmap

        self.config = from_options(ColmapSiftConfig, options, "--feature-opt of sift-colmap")
        extraction = pycolmap.FeatureExtractionOptions()
        extraction.num_threads = 1
        extraction.max_image_size = -1  # resize_max below, with OpenCV's area filter like sift
        sift = extraction.sift
        sift.max_num_features = self.config.max_keypoints
        sift.peak_threshold = self.config.peak_threshold
        sift.edge_threshold = self.config.edge_threshold
        sift.first_octave = self.config.first_octave
        sift.normalization = pycolmap.Normalization.L1_ROOT if self.config.root else pycolmap.Normalization.L2
        self._version = pycolmap.__version__
        with quiet_colmap():  # its "Creating SIFT CPU feature extractor" line
            self._sift = pycolmap.FeatureExtractor.create(extraction, pycolmap.Device.cpu)

    def identity(self) -> dict[str, Any]:
        return {"name": "sift-colmap", "pycolmap": self._version, **asdict(self.config)}

    def _extract_one(self, image: np.ndarray) -> LocalFeatures:
        """image (H, W) uint8 → at most ``max_keypoints`` features."""
        small, scale = resize_max(image, self.config.resize_max)
        keypoints, descriptors = self._sift.extract_from_float32_array(
            np.multiply(small, np.float32(1 / 255), dtype=np.float32)
        )
        image_size = (image.shape[1], image.shape[0])
        if not len(keypoints):
            return no_features(image_size)
        shape = np.array(
            [(k.x, k.y, k.compute_scale(), k.compute_orientation()) for k in keypoints], np.float32
        )  # (N, 4)
        # COLMAP caps the detections, then gives some a second orientation: keep the
        # coarsest max_keypoints, as its own cap does.
        order = np.argsort(-shape[:, 2], kind="stable")[: self.config.max_keypoints]
        shape = shape[order]
        rows = np.asarray(descriptors.data, np.float32)[order]
        rows *= np.float32(1 / 512)  # COLMAP stores round(512 · v) of the unit descriptor v
        rows /= np.linalg.norm(rows, axis=1, keepdims=True) + np.float32(1e-8)
        scales = shape[:, 2] / np.float32(scale)
        return LocalFeatures(
            keypoints=to_original_pixels(shape[:, :2] - np.float32(0.5), scale),
            descriptors=rows,
            scores=scales,
            image_size=image_size,
            extras={"scales": scales, "oris": shape[:, 3]},
        )
