"""Images only → pycolmap reconstruction with nocvl's features → localize a night photo."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pycolmap
import pytest

from nocvl.config import LocalizationConfig
from nocvl.datasets.colmap_scene import load_colmap_scene
from nocvl.errors import ConfigError, NocvlError
from nocvl.features.base import extract_features
from nocvl.features.sift import SiftExtractor
from nocvl.localize import ReferenceIndex, localize_query
from nocvl.matching.base import match_pairs
from nocvl.matching.mnn import MutualNNMatcher
from nocvl.sfm.reconstruct import ReconstructionConfig, ensure_reference_model, exhaustive_pairs, reconstruct

from test_colmap_scene import scene_folder, write_jpeg


def test_exhaustive_pairs() -> None:
    names = [f"{i}.jpg" for i in range(5)]
    pairs = exhaustive_pairs(names[::-1])
    assert len(pairs) == 10 and len(set(map(frozenset, pairs))) == 10 and all(a < b for a, b in pairs)


def test_options_and_too_few_images(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="unknown reconstruction pairs"):
        ReconstructionConfig(pairs="sequential")
    write_jpeg(tmp_path / "mapping" / "a.jpg")
    with pytest.raises(NocvlError, match="too few to reconstruct"):
        reconstruct(tmp_path, ["mapping/a.jpg"], SiftExtractor(), MutualNNMatcher(), tmp_path / "f.h5",
                    tmp_path / "m.h5", tmp_path / "model")


def test_a_scene_with_a_model_is_left_alone(tmp_path: Path) -> None:
    scene, _ = scene_folder(tmp_path)
    dataset = load_colmap_scene(str(scene), tmp_path)
    assert ensure_reference_model(dataset, SiftExtractor(), MutualNNMatcher(), tmp_path / "f.h5",
                                  tmp_path / "m.h5", tmp_path / "ws") is dataset


@pytest.mark.slow
def test_sacre_coeur_images_only_to_night_localization(shared_data: Path, tmp_path: Path) -> None:
    dataset = load_colmap_scene(f"colmap:{shared_data / 'sacre_coeur'}", tmp_path)
    assert len(dataset.database) == 10 and [q.name for q in dataset.queries] == ["query/night.jpg"]
    extractor, matcher = SiftExtractor(max_keypoints=2048, resize_max=1024), MutualNNMatcher()
    features, matches = tmp_path / "features.h5", tmp_path / "matches.h5"
    logs: list[str] = []
    built = ensure_reference_model(dataset, extractor, matcher, features, matches, tmp_path / "ws", logs.append)
    model = pycolmap.Reconstruction(str(built.reference_model))
    assert model.num_reg_images() >= 8 and model.num_points3D() >= 200
    assert set(built.database) == {image.name for image in model.images.values()}
    assert "reconstruction" not in built.metadata and logs and "registered" in logs[0]
    stamp = (built.reference_model / "points3D.bin").stat().st_mtime_ns
    again = ensure_reference_model(dataset, extractor, matcher, features, matches, tmp_path / "ws", logs.append)
    assert again.reference_model == built.reference_model and len(logs) == 1
    assert (built.reference_model / "points3D.bin").stat().st_mtime_ns == stamp
    rebuilt = reconstruct(built.image_root, dataset.database, extractor, matcher, features, matches,
                          tmp_path / "rebuilt", log=logs.append)  # seeded: the same model again
    assert rebuilt.num_points3D() == model.num_points3D()
    for image in rebuilt.images.values():
        assert np.array_equal(image.projection_center(), model.find_image_with_name(image.name).projection_center())

    (query,) = built.queries
    extract_features(extractor, built.image_root, [query.name], features)
    match_pairs(matcher, features, [(query.name, db) for db in built.database], matches)
    with h5py.File(features, "r") as f, h5py.File(matches, "r") as m:
        result = localize_query(query, list(built.database), ReferenceIndex(model), f, m, LocalizationConfig())
    assert result.localized and result.num_inliers >= 30
    centers = np.array([image.projection_center() for image in model.images.values()])
    spread = np.linalg.norm(centers - centers.mean(axis=0), axis=1).max()
    assert np.linalg.norm(result.pose.center - centers.mean(axis=0)) < 3 * spread  # among the day cameras
