"""DenseVLAD-style weight-free retrieval: VLAD over dense RootSIFT.

Dense SIFT on a regular grid at several patch sizes, RootSIFT, hard assignment to a
k-means vocabulary learned on the database (faiss, seeded), residual sums per word,
intra-normalisation, signed square root (power normalisation) and L2 — after Jégou et
al. 2010, Arandjelović & Zisserman 2013 ("All about VLAD") and Torii et al. 2015.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import faiss
import numpy as np

from ..config import file_sha256, stable_hash
from ..features.base import resize_max
from ..features.sift import root_sift
from ..images import iter_images
from ..io.atomic import atomic_path


@dataclass(frozen=True)
class VladConfig:
    num_words: int = 64
    image_max_side: int = 480
    grid_step: int = 8
    patch_sizes: tuple[int, ...] = (12, 18, 24)
    vocabulary_samples: int = 150_000  # descriptors sampled from the database for k-means
    kmeans_iterations: int = 25
    seed: int = 0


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


def dense_sift(gray: np.ndarray, patch_size: int, step: int) -> np.ndarray:
    """SIFT-like descriptors (4×4 cells × 8 orientations) on a grid, as vl_dsift computes
    them: orientation channels pooled over cells with a bilinear (triangular) kernel,
    sampled at the cell centres; normalise, clip at 0.2, normalise."""
    cell = patch_size / 4
    channels = orientation_channels(gray)
    radius = max(1, int(round(cell)))
    kernel = np.concatenate([np.arange(1, radius + 1), np.arange(radius - 1, 0, -1)]).astype(np.float32)
    kernel /= kernel.sum()
    pooled = np.stack([cv2.sepFilter2D(c, -1, kernel, kernel) for c in channels])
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
    descriptors /= np.linalg.norm(descriptors, axis=1, keepdims=True) + 1e-7
    descriptors = np.minimum(descriptors, 0.2)
    descriptors /= np.linalg.norm(descriptors, axis=1, keepdims=True) + 1e-7
    return descriptors.astype(np.float32)


class VladRetriever:
    def __init__(self, **options: Any):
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
        return np.concatenate([
            root_sift(dense_sift(gray, size, self.config.grid_step))
            for size in self.config.patch_sizes
        ])

    def prepare(self, image_root: Path, database: list[str], workdir: Path) -> None:
        """Learn (or load the cached) vocabulary from the database images."""
        key = stable_hash({"config": asdict(self.config), "database": sorted(database)})
        path = Path(workdir) / f"vlad-vocabulary-{key}.npy"
        if not path.exists():
            self._write_vocabulary(image_root, sorted(database), path)
        self._centroids = np.load(path)
        self._vocabulary_path = path

    def _write_vocabulary(self, image_root: Path, database: list[str], path: Path) -> None:
        from tqdm import tqdm

        rng = np.random.default_rng(self.config.seed)
        per_image = max(1, self.config.vocabulary_samples // max(1, len(database)))
        samples = []
        for _, image in tqdm(iter_images(image_root, database), total=len(database),
                             desc="VLAD vocabulary", unit="img", leave=False):
            descriptors = self.dense_root_sift(image)
            take = rng.choice(len(descriptors), min(per_image, len(descriptors)), replace=False)
            samples.append(descriptors[np.sort(take)])
        data = np.ascontiguousarray(np.concatenate(samples), dtype=np.float32)
        kmeans = faiss.Kmeans(128, self.config.num_words, niter=self.config.kmeans_iterations,
                              seed=self.config.seed, verbose=False)
        kmeans.train(data)
        with atomic_path(path) as temporary:
            with open(temporary, "wb") as handle:
                np.save(handle, kmeans.centroids.astype(np.float32))

    def identity(self) -> dict[str, Any]:
        if self._vocabulary_path is None:
            raise RuntimeError("VladRetriever.prepare must run before identity")
        return {"name": "vlad", "dim": self.dim, **asdict(self.config),
                "vocabulary_sha256": file_sha256(self._vocabulary_path)}

    def vlad(self, descriptors: np.ndarray) -> np.ndarray:
        assert self._centroids is not None, "prepare() first"
        centroids = self._centroids
        vector = np.zeros_like(centroids)
        if len(descriptors):
            distances = (descriptors ** 2).sum(1)[:, None] - 2 * descriptors @ centroids.T
            words = distances.argmin(axis=1)
            np.add.at(vector, words, descriptors - centroids[words])
        norms = np.linalg.norm(vector, axis=1, keepdims=True)
        vector = np.where(norms > 0, vector / np.maximum(norms, 1e-12), 0)  # intra-normalisation
        vector = np.sign(vector) * np.sqrt(np.abs(vector))  # power normalisation
        flat = vector.reshape(-1)
        return (flat / max(np.linalg.norm(flat), 1e-12)).astype(np.float32)

    def describe(self, images: list[np.ndarray]) -> np.ndarray:
        return np.stack([self.vlad(self.dense_root_sift(image)) for image in images])
