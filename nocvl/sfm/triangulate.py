"""Re-triangulate a reference model with the chosen local features at known poses.

As hloc does for Aachen: keep the database poses and cameras, pair database images
that were covisible in the original model, match them with the run's matcher, drop
matches that disagree with the known epipolar geometry, and let COLMAP's point
triangulator build tracks (pycolmap 4.x: rigs and frames are written to the database
too; without them COLMAP silently triangulates nothing, so the point count is checked).
"""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import pycolmap
from tqdm import tqdm

from ..errors import NocvlError
from ..io.atomic import scratch_dir
from ..io.colmap import quiet_colmap, write_model
from ..io.h5 import open_for_reading, read_matches
from ..matching.base import unique_pairs
from .model import images_by_name, poses_only_copy


@dataclass(frozen=True)
class TriangulationConfig:
    max_epipolar_error: float = 4.0  # pixels: matches farther from the known epipolar line are dropped
    min_pair_matches: int = 8  # pairs with fewer verified matches are not used


def covisibility_pairs(reference: pycolmap.Reconstruction, num_pairs: int) -> list[tuple[str, str]]:
    """For each image, the ``num_pairs`` images sharing most 3-D points (hloc's covisibility)."""
    observers: dict[int, set[int]] = defaultdict(set)
    for point_id, point in reference.points3D.items():
        for element in point.track.elements:
            observers[point_id].add(element.image_id)
    shared: dict[int, Counter[int]] = defaultdict(Counter)
    for images in observers.values():
        for image_id in images:
            shared[image_id].update(images - {image_id})
    names = {image_id: image.name for image_id, image in reference.images.items()}
    pairs = []
    for image_id in sorted(reference.reg_image_ids()):
        ranked = sorted(shared[image_id].items(), key=lambda item: (-item[1], item[0]))
        pairs += [(names[image_id], names[other]) for other, _ in ranked[:num_pairs]]
    return pairs


def pose_pairs(
    reference: pycolmap.Reconstruction,
    num_pairs: int,
    max_angle_deg: float = 60.0,
    only: set[str] | None = None,
) -> list[tuple[str, str]]:
    """For each image (or each in ``only``), the ``num_pairs`` nearest cameras that look
    within ``max_angle_deg`` of the same direction: overlap guessed from the known poses,
    for images the model gives no covisible partner."""
    images = [reference.image(i) for i in sorted(reference.reg_image_ids())]
    centers = np.array([np.asarray(image.projection_center()) for image in images])
    directions = np.array([np.asarray(image.viewing_direction()) for image in images])
    cos_limit = np.cos(np.radians(max_angle_deg))
    pairs = []
    for index, image in enumerate(images):
        if only is not None and image.name not in only:
            continue
        distance = np.linalg.norm(centers - centers[index], axis=1)
        candidates = [
            j
            for j in np.argsort(distance, kind="stable")
            if j != index and directions[j] @ directions[index] >= cos_limit
        ]
        pairs += [(image.name, images[j].name) for j in candidates[:num_pairs]]
    return pairs


def reference_pairs(reference: pycolmap.Reconstruction, num_pairs: int) -> list[tuple[str, str]]:
    """Covisible pairs, completed from the poses for images with too few partners."""
    pairs = covisibility_pairs(reference, num_pairs)
    partners = Counter(a for a, _ in pairs)
    lacking = {image.name for image in reference.images.values() if partners[image.name] < num_pairs}
    return pairs + pose_pairs(reference, num_pairs, only=lacking) if lacking else pairs


def epipolar_errors(
    points0: np.ndarray,
    points1: np.ndarray,
    image0: pycolmap.Image,
    camera0: pycolmap.Camera,
    image1: pycolmap.Image,
    camera1: pycolmap.Camera,
) -> np.ndarray:
    """Symmetric distance (pixels, via the mean focal length) of COLMAP-convention
    points to the epipolar lines that the known poses imply."""
    cam1_from_cam0 = image1.cam_from_world() * image0.cam_from_world().inverse()
    essential = pycolmap.essential_matrix_from_pose(cam1_from_cam0)
    x0 = np.c_[camera0.cam_from_img(points0), np.ones(len(points0))]
    x1 = np.c_[camera1.cam_from_img(points1), np.ones(len(points1))]
    lines1 = x0 @ essential.T  # epipolar lines in image 1
    lines0 = x1 @ essential  # epipolar lines in image 0
    residual = np.abs(np.sum(x1 * lines1, axis=1))
    distance1 = residual / np.maximum(np.linalg.norm(lines1[:, :2], axis=1), 1e-12)
    distance0 = residual / np.maximum(np.linalg.norm(lines0[:, :2], axis=1), 1e-12)
    return np.maximum(distance0 * camera0.mean_focal_length(), distance1 * camera1.mean_focal_length())


def _write_database(
    database_path: Path,
    empty: pycolmap.Reconstruction,
    features: h5py.File,
    matches: h5py.File,
    pairs: Sequence[tuple[str, str]],
    config: TriangulationConfig,
) -> int:
    """Fill a COLMAP database; returns the number of verified pairs."""
    by_name = images_by_name(empty)
    keypoints: dict[str, np.ndarray] = {}
    verified = 0
    with pycolmap.Database.open(str(database_path)) as database:
        for camera in empty.cameras.values():
            database.write_camera(camera, use_camera_id=True)
        for rig in empty.rigs.values():
            database.write_rig(rig, use_rig_id=True)
        for frame in empty.frames.values():
            database.write_frame(frame, use_frame_id=True)
        for name, image in by_name.items():
            if name not in features:
                raise NocvlError(
                    f"the features file {features.filename} has no keypoints for "
                    f"database image '{name}'. Fix: extract features for all database images"
                )
            keypoints[name] = features[name]["keypoints"][()].astype(np.float64) + 0.5  # COLMAP pixels
            database.write_image(image, use_image_id=True)
            database.write_keypoints(image.image_id, keypoints[name].astype(np.float32))
        for name0, name1 in tqdm(pairs, desc="verify database pairs", unit="pair", leave=False):
            indices, _ = read_matches(matches, name0, name1)
            image0, image1 = by_name[name0], by_name[name1]
            if len(indices):
                errors = epipolar_errors(
                    keypoints[name0][indices[:, 0]],
                    keypoints[name1][indices[:, 1]],
                    image0,
                    empty.cameras[image0.camera_id],
                    image1,
                    empty.cameras[image1.camera_id],
                )
                indices = indices[errors <= config.max_epipolar_error]
            if len(indices) < config.min_pair_matches:
                continue
            inliers = indices.astype(np.uint32)
            database.write_matches(image0.image_id, image1.image_id, inliers)
            geometry = pycolmap.TwoViewGeometry()
            geometry.inlier_matches = inliers
            geometry.config = pycolmap.TwoViewGeometryConfiguration.CALIBRATED
            database.write_two_view_geometry(image0.image_id, image1.image_id, geometry)
            verified += 1
    return verified


def triangulate_reference(
    reference: pycolmap.Reconstruction,
    image_root: Path,
    features_path: Path,
    matches_path: Path,
    pairs: Sequence[tuple[str, str]],
    output: Path,
    config: TriangulationConfig = TriangulationConfig(),
    scratch: Path | None = None,
) -> pycolmap.Reconstruction:
    """Write to ``output`` a model with the poses of ``reference`` and new 3-D points.

    COLMAP's database and model are built in a temporary folder under ``scratch`` (a run
    passes ``<cache>/tmp``, which it empties at its next start; None: the system's)."""
    empty = poses_only_copy(reference)
    known = set(images_by_name(empty))
    pairs = [(a, b) for a, b in unique_pairs(pairs) if a in known and b in known]
    with scratch_dir(scratch, "nocvl-triangulation-") as folder:
        database_path = folder / "database.db"
        with (
            open_for_reading(features_path, "local features") as features,
            open_for_reading(matches_path, "matching") as matches,
        ):
            verified = _write_database(database_path, empty, features, matches, pairs, config)
        if verified == 0:
            raise NocvlError(
                f"no database pair of {matches_path} kept {config.min_pair_matches} matches "
                "consistent with the known poses. Fix: check the reference model's poses "
                "and that features were extracted from the same images"
            )
        model_dir = folder / "model"
        model_dir.mkdir()
        with quiet_colmap():
            triangulated = pycolmap.triangulate_points(
                empty,
                str(database_path),
                str(image_root),
                str(model_dir),
                clear_points=True,
                options=pycolmap.IncrementalPipelineOptions(),
                refine_intrinsics=False,
            )
    if triangulated.num_points3D() == 0:
        raise NocvlError(
            f"triangulation from {verified} verified pairs produced no 3-D points "
            "(pycolmap's database needs rigs and frames in 4.x); report this as a bug"
        )
    write_model(triangulated, output)
    return triangulated
