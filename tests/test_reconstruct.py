"""Images only → pycolmap reconstruction with nocvl's features → localize a night photo."""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path

import h5py
import numpy as np
import pycolmap
import pytest
from test_colmap_scene import rotation_about_y, scene_folder

from nocvl.config import LocalizationConfig, ReconstructionConfig
from nocvl.datasets.base import ModelToBuild
from nocvl.datasets.colmap_scene import load_colmap_scene
from nocvl.errors import ConfigError, NocvlError
from nocvl.features.sift import SiftExtractor
from nocvl.io.text import CameraSpec, Pose
from nocvl.localize import ReferenceIndex, localize_query
from nocvl.matching.mnn import MutualNNMatcher
from nocvl.sfm.reconstruct import exhaustive_pairs
from nocvl.sfm.triangulate import epipolar_errors
from nocvl.steps.components import Component, LocalMatching
from nocvl.steps.features import extract_features
from nocvl.steps.matches import match_pairs
from nocvl.steps.reference import reconstructed_model
from nocvl.workspace import Workspace


def components(extractor, matcher) -> LocalMatching:
    return LocalMatching(
        Component("features", None, extractor),
        Component("matcher", None, matcher),
        (extractor.identity(), matcher.identity()),
    )


def test_exhaustive_pairs() -> None:
    names = [f"{i}.jpg" for i in range(5)]
    pairs = exhaustive_pairs(names[::-1])
    assert len(pairs) == 10 and len(set(map(frozenset, pairs))) == 10 and all(a < b for a, b in pairs)


def test_epipolar_errors_vanish_on_true_matches_and_equal_the_hand_built_essential_matrix() -> None:
    camera = CameraSpec("PINHOLE", 640, 480, (500.0, 500.0, 320.0, 240.0)).to_pycolmap()
    camera.camera_id = 1
    poses = [Pose(np.eye(3), np.zeros(3)), Pose(rotation_about_y(10.0), np.array([-1.0, 0.2, 0.3]))]
    model = pycolmap.Reconstruction()
    model.add_camera_with_trivial_rig(camera)
    for image_id, pose in enumerate(poses, start=1):
        image = pycolmap.Image(name=f"{image_id}.jpg", camera_id=1, image_id=image_id)
        model.add_image_with_trivial_frame(image, pose.to_rigid3d())
    image0, image1 = model.image(1), model.image(2)
    rng = np.random.default_rng(0)
    world = rng.uniform([-3, -2, 6], [3, 2, 12], (50, 3))
    pixels = [np.array([camera.img_from_cam(p) for p in world @ pose.R.T + pose.t]) for pose in poses]
    assert epipolar_errors(*pixels[:1], pixels[1], image0, camera, image1, camera).max() < 1e-6

    points0, points1 = rng.uniform([0, 0], [640, 480], (2, 50, 2))  # no match: errors of many pixels
    R = poses[1].R @ poses[0].R.T
    t = poses[1].t - R @ poses[0].t
    essential = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ R
    x0, x1 = (np.c_[(p - [320, 240]) / 500, np.ones(len(p))] for p in (points0, points1))
    residual = np.abs(np.sum(x1 * (x0 @ essential.T), axis=1))
    expected = 500 * np.maximum(
        residual / np.linalg.norm((x1 @ essential)[:, :2], axis=1),
        residual / np.linalg.norm((x0 @ essential.T)[:, :2], axis=1),
    )
    errors = epipolar_errors(points0, points1, image0, camera, image1, camera)
    assert expected.min() > 1 and np.allclose(errors, expected, rtol=1e-9)


def test_options_and_too_few_images(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="unknown reconstruction pairs"):
        ReconstructionConfig(pairs="sequential")
    scene, _ = scene_folder(tmp_path)
    dataset = load_colmap_scene(str(scene), tmp_path)
    to_build = ModelToBuild(ReconstructionConfig(), described_in=scene)
    few = replace(dataset, database=dataset.database[:1], model_to_build=to_build)
    with pytest.raises(NocvlError, match="too few to reconstruct"):
        reconstructed_model(few, components(SiftExtractor(), MutualNNMatcher()), Workspace(tmp_path / "ws"))


def test_a_scene_with_a_model_is_left_alone(tmp_path: Path) -> None:
    scene, _ = scene_folder(tmp_path)
    dataset = load_colmap_scene(str(scene), tmp_path)
    assert dataset.model_to_build is None
    assert (
        reconstructed_model(
            dataset, components(SiftExtractor(), MutualNNMatcher()), Workspace(tmp_path / "ws")
        )
        is None
    )


@pytest.mark.slow
def test_sacre_coeur_images_only_to_night_localization(shared_data: Path, tmp_path: Path, caplog) -> None:
    dataset = load_colmap_scene(f"colmap:{shared_data / 'sacre_coeur'}", tmp_path)
    assert len(dataset.database) == 10 and [q.name for q in dataset.queries] == ["query/night.jpg"]
    extractor, matcher = SiftExtractor(max_keypoints=2048, resize_max=1024), MutualNNMatcher()
    workspace = Workspace(tmp_path / "ws")
    with caplog.at_level(logging.INFO, logger="nocvl"):
        step = reconstructed_model(dataset, components(extractor, matcher), workspace)
    assert step is not None and step.computed == 1 and step.path == step.dataset.reference_model
    built = step.dataset
    model = pycolmap.Reconstruction(str(built.reference_model))
    assert model.num_reg_images() >= 8 and model.num_points3D() >= 200
    assert set(built.database) == {image.name for image in model.images.values()}
    logs = [r.getMessage() for r in caplog.records if "registered" in r.getMessage()]
    assert built.model_to_build is None and len(logs) == 1
    stamp = (built.reference_model / "points3D.bin").stat().st_mtime_ns
    again = reconstructed_model(dataset, components(extractor, matcher), workspace)
    assert (
        again is not None and again.computed == 0 and again.dataset.reference_model == built.reference_model
    )
    assert (built.reference_model / "points3D.bin").stat().st_mtime_ns == stamp
    # seeded: the same model again from scratch (a fresh cache)
    rebuilt = pycolmap.Reconstruction(
        str(reconstructed_model(dataset, components(extractor, matcher), Workspace(tmp_path / "ws2")).path)
    )
    assert rebuilt.num_points3D() == model.num_points3D()
    features, matches = workspace.features(extractor.identity()), tmp_path / "query-matches.h5"
    for image in rebuilt.images.values():
        assert np.array_equal(
            image.projection_center(), model.find_image_with_name(image.name).projection_center()
        )

    (query,) = built.queries
    extract_features(extractor, built.image_root, [query.name], features)
    match_pairs(matcher, features, [(query.name, db) for db in built.database], matches)
    with h5py.File(features, "r") as f, h5py.File(matches, "r") as m:
        result = localize_query(
            query, list(built.database), ReferenceIndex(model), f, m, LocalizationConfig()
        )
    assert result.localized and result.num_inliers >= 30
    centers = np.array([image.projection_center() for image in model.images.values()])
    spread = np.linalg.norm(centers - centers.mean(axis=0), axis=1).max()
    assert np.linalg.norm(result.pose.center - centers.mean(axis=0)) < 3 * spread  # among the day cameras
