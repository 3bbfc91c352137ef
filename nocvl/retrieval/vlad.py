"""Weight-free and learned-local-feature VLAD retrieval.

``--retrieval vlad`` (no ``features`` option) is DenseVLAD-style: dense SIFT on a regular
grid at several patch sizes, RootSIFT, after Torii et al. 2015. ``--retrieval-opt
features=disk`` (any registered extractor: ``aliked-n16``, ``xfeat``, ``sift``, …)
aggregates that extractor's keypoint descriptors instead: learned descriptors trained for
illumination change are the VPR literature's answer when no global weights are at hand.
Both learn a k-means vocabulary on the database (faiss, seeded, cached by content) and
aggregate with :func:`nocvl.retrieval.aggregate.vlad`.

The local features of the ``features`` variant are read from a standard features.h5
(:mod:`nocvl.features.base`) that the global-descriptor step fills first
(:func:`nocvl.steps.descriptors.global_descriptors`): the cache file of that extractor, so
when a run's ``--features`` is the same extractor the matching step finds every image
already extracted, and vice versa.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import h5py
import numpy as np

from ..config import ComponentConfig, file_sha256, stable_hash
from ..errors import ConfigError
from ..features.base import read_features, resize_max
from ..features.sift import root_sift
from ..images import iter_images
from ..io.atomic import atomic_path
from ..options import check_options, from_options
from .aggregate import ASSIGNMENTS, learn_vocabulary, vlad


@dataclass(frozen=True)
class VladConfig:
    num_words: int = 64
    image_max_side: int = 480
    grid_step: int = 8
    patch_sizes: tuple[int, ...] = (12, 18, 24)
    vocabulary_samples: int = 150_000  # descriptors sampled from the database for k-means
    kmeans_iterations: int = 25
    seed: int = 0
    assignment: str = "nearest"  # or "inner-product", "cosine": see nocvl.retrieval.aggregate.assign
    min_contrast: float = 0.0  # leave out flat patches (see dense_sift); 0 keeps every patch

    def __post_init__(self) -> None:
        if self.assignment not in ASSIGNMENTS:
            raise ConfigError(
                f"--retrieval-opt assignment={self.assignment}: valid are {', '.join(ASSIGNMENTS)}"
            )


def orientation_channels(gray: np.ndarray, bins: int = 8) -> np.ndarray:
    """(bins, H, W) gradient magnitude split over orientation bins by linear interpolation."""
    image = cv2.GaussianBlur(gray.astype(np.float32) / 255.0, (0, 0), 0.8)
    gx = cv2.Sobel(image, cv2.CV_32F, 1, 0, ksize=1)
    gy = cv2.Sobel(image, cv2.CV_32F, 0, 1, ksize=1)
    magnitude = np.sqrt(gx * gx + gy * gy)
    position = (np.arctan2(gy, gx) % (2 * np.pi)) / (2 * np.pi) * bins
    lower = np.floor(position).astype(np.int64) % bins
    weight_upper = position - np.floor(position)
    channels = np.zeros((bins, *gray.shape), np.float32)
    rows, cols = np.indices(gray.shape)
    np.add.at(channels, (lower, rows, cols), magnitude * (1 - weight_upper))
    np.add.at(channels, ((lower + 1) % bins, rows, cols), magnitude * weight_upper)
    return channels


def dense_sift(gray: np.ndarray, patch_size: int, step: int, min_contrast: float = 0.0) -> np.ndarray:
    """SIFT-like descriptors (4×4 cells × 8 orientations) on a grid, as vl_dsift computes
    them: orientation channels pooled over cells with a bilinear (triangular) kernel,
    sampled at the cell centres; normalise, clip at 0.2, normalise. Patches whose descriptor
    norm before normalising (gradient energy, image in [0, 1]) is below ``min_contrast`` are
    left out, as vl_phow's contrast threshold does: normalising a flat patch turns its
    noise into a full-length descriptor."""
    cell = patch_size / 4
    channels = orientation_channels(gray)
    radius = max(1, int(round(cell)))
    kernel = np.concatenate([np.arange(1, radius + 1), np.arange(radius - 1, 0, -1)]).astype(np.float32)
    kernel /= kernel.sum()
    # float32 like the channels (OpenCV keeps the depth, which its stubs do not say): no cast happens
    pooled = np.stack([cv2.sepFilter2D(c, -1, kernel, kernel) for c in channels], dtype=np.float32)
    height, width = gray.shape
    half = patch_size / 2
    ys = np.arange(half, height - half + 1e-6, step)
    xs = np.arange(half, width - half + 1e-6, step)
    offsets = (np.arange(4) - 1.5) * cell
    cell_rows = np.clip(np.round(ys[:, None] + offsets[None, :]).astype(int), 0, height - 1)
    cell_cols = np.clip(np.round(xs[:, None] + offsets[None, :]).astype(int), 0, width - 1)
    # (8, Ny, 4, Nx, 4) → (Ny, Nx, 4, 4, 8) → (Ny*Nx, 128)
    sampled = pooled[:, cell_rows[:, :, None, None], cell_cols[None, None, :, :]]
    descriptors = sampled.transpose(1, 3, 2, 4, 0).reshape(len(ys) * len(xs), 128)
    norms = np.linalg.norm(descriptors, axis=1, keepdims=True)
    if min_contrast > 0:
        keep = norms[:, 0] >= min_contrast
        descriptors, norms = descriptors[keep], norms[keep]
    descriptors /= norms + 1e-7
    descriptors = np.minimum(descriptors, 0.2)
    descriptors /= np.linalg.norm(descriptors, axis=1, keepdims=True) + 1e-7
    return descriptors.astype(np.float32)


def cached_vocabulary(
    path: Path, samples: Callable[[], np.ndarray], num_words: int, iterations: int, seed: int
) -> np.ndarray:
    """The (K, D) vocabulary stored at ``path``, learned from ``samples()`` the first time."""
    if not path.exists():
        centroids = learn_vocabulary(samples(), num_words, iterations, seed)
        with atomic_path(path) as temporary:
            with open(temporary, "wb") as handle:
                np.save(handle, centroids)
    return np.load(path)


def sample_rows(rng: np.random.Generator, descriptors: np.ndarray, count: int) -> np.ndarray:
    """At most ``count`` rows of ``descriptors``, drawn without replacement, in their order."""
    take = rng.choice(len(descriptors), min(count, len(descriptors)), replace=False)
    return descriptors[np.sort(take)]


def stored_samples(features_path: Path, names: list[str], count: int, seed: int) -> np.ndarray:
    """About ``count`` descriptors from a features.h5, the same number from each image (seeded)."""
    rng = np.random.default_rng(seed)
    per_image = max(1, count // max(1, len(names)))
    with h5py.File(features_path, "r") as handle:
        return np.concatenate(
            [sample_rows(rng, read_features(handle, name).descriptors, per_image) for name in names]
        )


class VladRetriever:
    """VLAD over dense RootSIFT: needs no weights at all."""

    def __init__(self, **options: Any):
        check_options(VladConfig, options, "--retrieval-opt of vlad")
        if "patch_sizes" in options:
            options["patch_sizes"] = tuple(options["patch_sizes"])
        self.config = VladConfig(**options)
        self.dim = self.config.num_words * 128
        self._centroids: np.ndarray | None = None
        self._vocabulary_path: Path | None = None

    def dense_root_sift(self, image: np.ndarray) -> np.ndarray:
        """(M, 128) RootSIFT descriptors on a regular grid at every patch size."""
        gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
        gray, _ = resize_max(gray, self.config.image_max_side)
        return np.concatenate(
            [
                root_sift(dense_sift(gray, size, self.config.grid_step, self.config.min_contrast))
                for size in self.config.patch_sizes
            ]
        )

    def prepare(self, image_root: Path, database: list[str], workdir: Path) -> None:
        """Learn (or load the cached) vocabulary from the database images."""
        config, database = self.config, sorted(database)
        learned_with = {k: v for k, v in asdict(config).items() if k != "assignment"}  # k-means ignores it
        key = stable_hash({"config": learned_with, "database": database})
        path = Path(workdir) / f"vlad-vocabulary-{key}.npy"

        def samples() -> np.ndarray:
            from tqdm import tqdm

            rng = np.random.default_rng(config.seed)
            per_image = max(1, config.vocabulary_samples // max(1, len(database)))
            return np.concatenate(
                [
                    sample_rows(rng, self.dense_root_sift(image), per_image)
                    for _, image in tqdm(
                        iter_images(image_root, database),
                        total=len(database),
                        desc="VLAD vocabulary",
                        unit="img",
                        leave=False,
                    )
                ]
            )

        self._centroids = cached_vocabulary(
            path, samples, config.num_words, config.kmeans_iterations, config.seed
        )
        self._vocabulary_path = path

    def identity(self) -> dict[str, Any]:
        if self._vocabulary_path is None:
            raise RuntimeError("VladRetriever.prepare must run before identity")
        return {
            "name": "vlad",
            "dim": self.dim,
            **asdict(self.config),
            "vocabulary_sha256": file_sha256(self._vocabulary_path),
        }

    def describe(self, images: list[np.ndarray]) -> np.ndarray:
        assert self._centroids is not None, "prepare() first"
        config = self.config
        return np.stack(
            [
                vlad(self.dense_root_sift(image), self._centroids, assignment=config.assignment)
                for image in images
            ]
        )


@dataclass(frozen=True)
class LocalVladConfig:
    num_words: int = 64
    residual_normalisation: bool = True  # see nocvl.retrieval.aggregate
    vocabulary_samples: int = 150_000  # descriptors sampled from the database for k-means
    kmeans_iterations: int = 25
    seed: int = 0


class LocalFeatureVlad:
    """VLAD over the keypoint descriptors of a registered local-feature extractor."""

    method = "vlad"  # names the vocabulary and descriptor files; subclasses aggregate differently
    config_type: type[Any] = LocalVladConfig  # a dataclass: subclasses name their own

    def __init__(self, features: str, feature_options: dict[str, Any] | None = None, **options: Any):
        from ..features import EXTRACTORS

        where = f"--retrieval-opt of {self.method} features={features}"
        factory = EXTRACTORS.load(features)
        check_options(factory, feature_options or {}, f"{where} feature_options")
        self.config = from_options(
            self.config_type, options, f"{where} (the extractor's options go in feature_options)"
        )
        self.extractor = factory(**(feature_options or {}))
        self.features = features
        self.features_config = ComponentConfig(features, dict(feature_options or {}))  # what workers rebuild
        self.features_path: Path | None = None  # the features.h5 to use; default: in prepare's workdir
        self._dim: int | None = None
        self._centroids: np.ndarray | None = None
        self._vocabulary_path: Path | None = None

    @property
    def dim(self) -> int:
        """num_words × the extractor's descriptor size (probed on a small noise image before ``prepare``)."""
        if self._dim is None:
            if self._centroids is not None:
                self._dim = self._centroids.size
            else:
                noise = np.random.default_rng(0).integers(0, 256, (96, 128, 3), dtype=np.uint8)
                probe = self.extractor.extract([self._as_input(noise)])[0]
                self._dim = self.config.num_words * probe.descriptors.shape[1]
        return self._dim

    def _as_input(self, image: np.ndarray) -> np.ndarray:
        """What the extractor wants: grayscale (H, W) for SIFT, RGB otherwise."""
        if self.extractor.grayscale and image.ndim == 3:
            return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        return image

    def use_features(self, features_path: Path) -> None:
        """Read local features from ``features_path``, which holds every image this
        retriever will see (the step fills it before ``prepare``)."""
        self.features_path = Path(features_path)

    def prepare(self, image_root: Path, database: list[str], workdir: Path) -> None:
        """Learn (or load the cached) vocabulary from a seeded sample of the database's
        stored local features."""
        config, database, features_id = self.config, sorted(database), self.extractor.identity()
        if self.features_path is None:
            raise RuntimeError(f"{type(self).__name__}.use_features must run before prepare")
        key = stable_hash({"config": asdict(config), "features": features_id, "database": database})
        path = Path(workdir) / f"{self.method}-{self.features}-vocabulary-{key}.npy"

        features_path = self.features_path

        def samples() -> np.ndarray:
            return stored_samples(features_path, database, config.vocabulary_samples, config.seed)

        self._centroids = cached_vocabulary(
            path, samples, config.num_words, config.kmeans_iterations, config.seed
        )
        self._vocabulary_path = path
        self._dim = self._centroids.size

    def identity(self) -> dict[str, Any]:
        if self._vocabulary_path is None:
            raise RuntimeError(f"{type(self).__name__}.prepare must run before identity")
        return {
            "name": f"{self.method}-{self.features}",
            "dim": self.dim,
            **asdict(self.config),
            "features": self.extractor.identity(),
            "vocabulary_sha256": file_sha256(self._vocabulary_path),
        }

    def aggregate(self, descriptors: np.ndarray) -> np.ndarray:
        """(dim,) unit VLAD of one image's (N, D) local descriptors."""
        assert self._centroids is not None, "prepare() first"
        return vlad(descriptors, self._centroids, self.config.residual_normalisation)

    def describe(self, images: list[np.ndarray]) -> np.ndarray:
        """From pixels, without the features file; images decoded as the features step decodes
        them (grayscale for SIFT) give exactly what :meth:`describe_stored` gives."""
        found = self.extractor.extract([self._as_input(image) for image in images])
        return np.stack([self.aggregate(features.descriptors) for features in found])

    def describe_stored(self, names: Iterable[str]) -> Iterator[tuple[str, np.ndarray]]:
        """(name, descriptor) for each image, from its features in the features file."""
        assert self.features_path is not None, "use_features() first"
        with h5py.File(self.features_path, "r") as handle:
            for name in names:
                yield name, self.aggregate(read_features(handle, name).descriptors)


def vlad_retriever(features: str | None = None, **options: Any) -> VladRetriever | LocalFeatureVlad:
    """``--retrieval vlad``: dense RootSIFT without ``features``, else that extractor's descriptors."""
    if features is None:
        return VladRetriever(**options)
    return LocalFeatureVlad(features, **options)


XFEAT_OPTIONS = {"max_keypoints": 2048}  # the cap benchmarks/bench_real.py measured


def xfeat_vlad(
    device: str = "auto", feature_options: dict[str, Any] | None = None, **options: Any
) -> LocalFeatureVlad:
    """``--retrieval vlad-xfeat`` (nocvl's default): ``vlad`` with ``features=xfeat`` at 2,048
    keypoints, the weight-free retriever that measured best on real night photos for its
    cost (docs/real_night.md); ``--device`` reaches XFeat."""
    return LocalFeatureVlad(
        "xfeat", {**XFEAT_OPTIONS, "device": device, **(feature_options or {})}, **options
    )
