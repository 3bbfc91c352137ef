"""A nocvl retrieval plug-in: "tiny image" descriptors (Torralba, Fergus & Freeman 2008).

nocvl only needs an object with ``dim``, ``prepare``, ``identity`` and ``describe``; it
never imports this package by name: the entry point in ``pyproject.toml`` (group
``nocvl.retrievers``) or ``--retrieval nocvl_example_retriever:TinyImageRetriever``
points at the class, and nocvl calls it with the ``--retrieval-opt`` options.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

__version__ = "0.1.0"


class TinyImageRetriever:
    def __init__(self, width: int = 16, height: int = 12):
        self.width, self.height = int(width), int(height)
        self.dim = self.width * self.height  # the descriptor length nocvl checks

    def prepare(self, image_root: Path, database: list[str], workdir: Path) -> None:
        """Nothing to learn from the database."""

    def identity(self) -> dict[str, Any]:
        """Everything the descriptors depend on: nocvl caches descriptors under it."""
        return {"name": "tiny-image", "version": __version__, "width": self.width,
                "height": self.height, "preprocessing": "gray, INTER_AREA, zero mean"}

    def describe(self, images: list[np.ndarray]) -> np.ndarray:
        """RGB uint8 (H, W, 3) images of any size → (B, dim) float32, unit L2 rows."""
        rows = []
        for image in images:
            gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
            tiny = cv2.resize(gray, (self.width, self.height), interpolation=cv2.INTER_AREA)
            vector = tiny.astype(np.float32).ravel()
            vector -= vector.mean()
            norm = np.linalg.norm(vector)
            rows.append(vector / norm if norm > 0 else np.full(self.dim, self.dim ** -0.5, np.float32))
        return np.stack(rows).astype(np.float32)
