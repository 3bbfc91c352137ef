"""The SIFT reference model that ships with a generated dataset (like Aachen's).

A dataset generator knows its database poses and which images overlap; this turns that
into a COLMAP model with 3-D points, so the dataset looks like a real release and the
pipeline's covisibility re-triangulation works on it unchanged.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import pycolmap

from ..features.base import extract_features
from ..features.sift import SiftExtractor
from ..io.text import read_pairs
from ..matching.base import match_pairs
from ..matching.mnn import MutualNNMatcher
from .triangulate import pose_pairs, triangulate_reference


def build_synthetic_reference(root: Path) -> None:
    """Triangulate ``3D-models/poses`` with SIFT over ``3D-models/db_pairs.txt`` into
    ``3D-models/synthetic``."""
    models = Path(root) / "3D-models"
    poses = pycolmap.Reconstruction(str(models / "poses"))
    pairs = read_pairs(models / "db_pairs.txt")
    listed = {name for pair in pairs for name in pair}
    pairs += pose_pairs(poses, 5, only={image.name for image in poses.images.values()} - listed)
    image_root = Path(root) / "images_upright"
    names = sorted(image.name for image in poses.images.values())
    with tempfile.TemporaryDirectory(prefix="nocvl-reference-") as scratch:
        features = Path(scratch) / "features.h5"
        matches = Path(scratch) / "matches.h5"
        extract_features(SiftExtractor(), image_root, names, features)
        match_pairs(MutualNNMatcher(), features, pairs, matches)
        triangulate_reference(poses, image_root, features, matches, pairs, models / "synthetic")
