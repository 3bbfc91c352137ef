"""colmap:<folder> and colmap:<file.toml> datasets, and the helpers other adapters share."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pycolmap
import pytest

from nocvl.cli import main
from nocvl.datasets.colmap_scene import (
    camera_from_exif,
    load_colmap_scene,
    matrix_to_pose,
    pose_from_camera_to_world,
    read_matrix_pose,
)
from nocvl.errors import InputFileError, MissingFileError, NocvlError
from nocvl.io.text import CameraSpec, Pose, write_poses, write_query_list

CAMERA = CameraSpec("SIMPLE_RADIAL", 64, 48, (60.0, 32.0, 24.0, 0.0))


def write_jpeg(path: Path, size: tuple[int, int] = (48, 64), value: int = 128) -> None:
    """A tiny valid JPEG (height, width) = ``size``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), np.full((*size, 3), value, np.uint8))


def rotation_about_y(degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def camera_poses(names: list[str]) -> dict[str, Pose]:
    """World→camera poses of cameras on a line along x, turning slightly."""
    poses = {}
    for i, name in enumerate(names):
        R = rotation_about_y(3.0 * i)
        poses[name] = Pose(R, -R @ np.array([2.0 * i, 0.0, 0.0]))
    return poses


def write_colmap_model(
    folder: Path, poses: dict[str, Pose], camera: CameraSpec = CAMERA, text: bool = False
) -> pycolmap.Reconstruction:
    """A small COLMAP model with ``poses`` and a few 3-D points each image observes."""
    reconstruction = pycolmap.Reconstruction()
    pycolmap_camera = camera.to_pycolmap()
    pycolmap_camera.camera_id = 1
    reconstruction.add_camera_with_trivial_rig(pycolmap_camera)
    points = np.array([[x, y, 10.0] for x in range(-2, 12, 3) for y in (-1.0, 1.0)])
    tracks: list[list] = [[] for _ in points]
    for image_id, (name, pose) in enumerate(poses.items(), start=1):
        local = points @ pose.R.T + pose.t
        seen = np.flatnonzero(local[:, 2] > 1.0)
        keypoints = np.array([pycolmap_camera.img_from_cam(local[i]) for i in seen]).reshape(-1, 2)
        reconstruction.add_image_with_trivial_frame(
            pycolmap.Image(name=name, keypoints=keypoints, camera_id=1, image_id=image_id), pose.to_rigid3d()
        )
        for point2D_idx, index in enumerate(seen):
            tracks[index].append(pycolmap.TrackElement(image_id, point2D_idx))
    for point, track in zip(points, tracks):
        if len(track) >= 2:
            reconstruction.add_point3D(point, pycolmap.Track(track))
    folder.mkdir(parents=True, exist_ok=True)
    (reconstruction.write_text if text else reconstruction.write_binary)(str(folder))
    return reconstruction


def scene_folder(root: Path, text_model: bool = False) -> tuple[Path, dict[str, Pose]]:
    """<root>/scene: images/{db,query}, sparse/0, queries.txt, ground_truth.txt."""
    scene = root / "scene"
    db = [f"db/{i}.jpg" for i in range(4)]
    queries = ["query/q0.jpg", "query/q1.jpg"]
    for name in db + queries:
        write_jpeg(scene / "images" / name)
    write_colmap_model(scene / "sparse" / "0", camera_poses(db), text=text_model)
    write_query_list(scene / "queries.txt", {name: CAMERA for name in queries})
    truth = {name: pose for name, pose in zip(queries, camera_poses(["a", "b"]).values())}
    write_poses(scene / "ground_truth.txt", truth)
    return scene, truth


@pytest.mark.parametrize("text_model", [False, True])
def test_folder_scene(tmp_path: Path, text_model: bool) -> None:
    scene, truth = scene_folder(tmp_path, text_model)
    dataset = load_colmap_scene(f"colmap:{scene}", tmp_path / "unused")
    assert dataset.name == "scene"
    assert dataset.image_root == scene / "images"
    assert dataset.database == tuple(f"db/{i}.jpg" for i in range(4))
    assert [q.name for q in dataset.queries] == list(truth)
    assert all(q.camera == CAMERA for q in dataset.queries)
    assert dataset.reference_model == scene / "sparse" / "0"
    assert dataset.model_to_build is None
    for name, pose in truth.items():
        assert np.allclose(dataset.ground_truth[name].R, pose.R, atol=1e-8)
        assert np.allclose(dataset.ground_truth[name].t, pose.t, atol=1e-8)


def test_relative_path_is_tried_against_the_data_root(tmp_path: Path) -> None:
    scene_folder(tmp_path)
    assert load_colmap_scene("scene", tmp_path).name == "scene"


def test_toml_scene_with_7scenes_poses(tmp_path: Path) -> None:
    scene = tmp_path / "seven"
    db = ["seq-01/frame-000000.color.png", "seq-01/frame-000001.color.png", "seq-01/frame-000002.color.png"]
    queries = ["seq-02/frame-000000.color.png", "seq-02/frame-000001.color.png"]
    for name in db + queries:
        write_jpeg(scene / "data" / name)
    write_colmap_model(scene / "reference", camera_poses(db))
    write_query_list(scene / "test.txt", {name: CAMERA for name in queries})
    truth = camera_poses(queries)
    for name, pose in truth.items():  # 7-Scenes files: 4×4 camera→world
        matrix = np.eye(4)
        matrix[:3, :3], matrix[:3, 3] = pose.R.T, pose.center
        path = scene / "poses" / name.replace(".color.png", ".pose.txt")
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savetxt(path, matrix)
    (scene / "scene.toml").write_text(
        'name = "seven"\nimage_root = "data"\nmodel = "reference"\nqueries = "test.txt"\n'
        'ground_truth = "poses"\n[conditions]\n"seq-02/frame-000001.color.png" = "night"\n'
    )
    dataset = load_colmap_scene(f"colmap:{scene / 'scene.toml'}", tmp_path)
    assert dataset.name == "seven" and dataset.image_root == scene / "data"
    assert [q.condition for q in dataset.queries] == ["unknown", "night"]
    for name, pose in truth.items():
        assert np.allclose(dataset.ground_truth[name].R, pose.R) and np.allclose(
            dataset.ground_truth[name].t, pose.t
        )


def test_json_dataset_file(tmp_path: Path) -> None:
    scene, _ = scene_folder(tmp_path)
    (scene / "d.json").write_text(json.dumps({"name": "j", "image_root": "images", "model": "sparse/0"}))
    dataset = load_colmap_scene(str(scene / "d.json"), tmp_path)
    assert dataset.name == "j" and len(dataset.queries) == 2


def test_images_only_scene_needs_reconstruction(tmp_path: Path) -> None:
    scene = tmp_path / "photos"
    for i in range(3):
        write_jpeg(scene / "mapping" / f"{i}.jpg", size=(30, 50))
    write_jpeg(scene / "query" / "night.jpg", size=(30, 50))
    dataset = load_colmap_scene(str(scene), tmp_path)
    assert dataset.image_root == scene
    assert dataset.database == ("mapping/0.jpg", "mapping/1.jpg", "mapping/2.jpg")
    assert dataset.model_to_build is not None and dataset.model_to_build.config.pairs == "exhaustive"
    assert dataset.model_to_build.described_in == scene
    assert not dataset.reference_model.exists()
    (query,) = dataset.queries
    # No EXIF: COLMAP's guess, focal = 1.2 × the longer side, principal point at the centre.
    assert query.camera == CameraSpec("SIMPLE_RADIAL", 50, 30, (1.2 * 50, 25.0, 15.0, 0.0))


def test_camera_from_exif_matches_pycolmap(tmp_path: Path) -> None:
    write_jpeg(tmp_path / "a.jpg", size=(20, 40))
    camera = camera_from_exif(tmp_path / "a.jpg")
    assert (camera.width, camera.height) == (40, 20) and camera.params[0] == pytest.approx(48.0)


def test_camera_to_world_matrix_conversion() -> None:
    pose = camera_poses(["x", "y"])["y"]
    matrix = np.eye(4)
    matrix[:3, :3], matrix[:3, 3] = pose.R.T, pose.center
    converted = pose_from_camera_to_world(matrix)
    assert np.allclose(converted.R, pose.R) and np.allclose(converted.t, pose.t)
    point = np.array([1.0, 2.0, 3.0])  # a point in camera coordinates maps back through the matrix
    assert np.allclose(matrix[:3, :3] @ point + matrix[:3, 3], converted.R.T @ (point - converted.t))


def test_bad_matrices_are_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(InputFileError, match="last row"):
        matrix_to_pose(tmp_path / "f.txt", 3, [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 1, 1])
    with pytest.raises(InputFileError, match="not a rotation"):
        matrix_to_pose(tmp_path / "f.txt", 3, [2, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1])
    (tmp_path / "p.pose.txt").write_text("1 0 0\n0 1 0\n")
    with pytest.raises(InputFileError, match="16 numbers"):
        read_matrix_pose(tmp_path / "p.pose.txt")


def test_errors(tmp_path: Path) -> None:
    with pytest.raises(MissingFileError, match="colmap:<folder>"):
        load_colmap_scene("colmap:nowhere", tmp_path)
    scene, _ = scene_folder(tmp_path)
    (scene / "bad.toml").write_text('modle = "sparse"\n')
    with pytest.raises(InputFileError, match="unknown key.*modle"):
        load_colmap_scene(str(scene / "bad.toml"), tmp_path)
    (scene / "broken.toml").write_text('name = "x\n')
    with pytest.raises(InputFileError, match="cannot parse"):
        load_colmap_scene(str(scene / "broken.toml"), tmp_path)
    (scene / "same.toml").write_text('image_root = "images"\nmodel = "sparse/0"\nqueries = "db"\n')
    with pytest.raises(NocvlError, match="both a database and a query"):
        load_colmap_scene(str(scene / "same.toml"), tmp_path)
    (scene / "images" / "db" / "2.jpg").unlink()
    with pytest.raises(MissingFileError, match="1 database image"):
        load_colmap_scene(str(scene), tmp_path)


def test_cli_reports_a_bad_scene_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    code = main(
        [
            "run",
            "--dataset",
            f"colmap:{tmp_path / 'absent'}",
            "--retrieval",
            "vlad",
            "--data-root",
            str(tmp_path),
            "--out",
            str(tmp_path / "out"),
        ]
    )
    error = capsys.readouterr().err.strip()
    assert code == 2 and len(error.splitlines()) == 1 and "absent" in error
