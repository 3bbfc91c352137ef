"""The synthetic city generator: layout, determinism, geometry, night rendering, cameras."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pycolmap
import pytest

from nocvl.datasets import DATASETS
from nocvl.datasets.aachen_layout import load_aachen_layout
from nocvl.datasets.synthetic import SYNTHETIC, SYNTHETIC_NIGHT, dataset_folder
from nocvl.datasets.synthetic import cameras as capture
from nocvl.datasets.synthetic import generate as generate_module
from nocvl.datasets.synthetic.cameras import CaptureConfig, coarse, facade_points, seen_fraction
from nocvl.datasets.synthetic.generate import GeneratorConfig, generate
from nocvl.datasets.synthetic.render import Camera, RenderConfig, rasterize, render_radiance
from nocvl.datasets.synthetic.scene import Scene, SceneConfig, StreetConfig, Surface, build_scene
from nocvl.datasets.synthetic.textures import Texture, mip_pyramid
from nocvl.errors import ConfigError, NocvlError
from nocvl.features.sift import SiftExtractor
from nocvl.images import read_image
from nocvl.io.text import Pose, read_pairs, read_poses, read_query_list
from nocvl.matching.mnn import MutualNNMatcher
from nocvl.retrieval.sun import parse_utc, solar_elevation

CONDITIONS = ("day", "night")


@pytest.fixture(scope="module")
def data_root(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("synthetic")


@pytest.fixture(scope="module")
def dataset(data_root) -> Path:
    """The test-size city: 56 database images (the square, as densely as the full city) and 12 query poses."""
    return generate(dataset_folder(data_root, 0.25, 0), scale=0.25, seed=0)


def info(root: Path) -> dict:
    return json.loads((root / "generator.json").read_text())


def db_cameras(root: Path) -> dict[str, Camera]:
    reconstruction = pycolmap.Reconstruction(str(root / "3D-models" / "poses"))
    cameras = {}
    for image in reconstruction.images.values():
        camera = reconstruction.cameras[image.camera_id]
        pose = Pose.from_rigid3d(image.cam_from_world())
        cameras[image.name] = Camera(camera.width, camera.height, camera.params[0], pose.R, pose.t)
    return cameras


def query_cameras(root: Path, condition: str) -> dict[str, Camera]:
    specs = read_query_list(root / "queries" / f"{condition}_time_queries_with_intrinsics.txt")
    poses = read_poses(root / "ground_truth" / f"{condition}_time_queries_poses.txt")
    return {
        name: Camera(spec.width, spec.height, spec.params[0], poses[name].R, poses[name].t)
        for name, spec in specs.items()
    }


def digest(root: Path) -> dict[str, str]:
    """Hashes of some images and of every text file of a generated dataset."""
    paths = sorted((root / "images_upright").rglob("*.jpg"))[::7]
    paths += sorted((root / "ground_truth").glob("*.txt")) + sorted((root / "queries").glob("*"))
    paths += [root / "3D-models" / "db_pairs.txt"]
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in paths}


# -- the files -------------------------------------------------------------------------


def test_layout_loads_with_the_aachen_reader(dataset):
    counts = info(dataset)["counts"]
    loaded = load_aachen_layout(dataset, "synthetic", CONDITIONS, model="poses")
    assert len(loaded.database) == counts["database"] >= 40
    assert all((loaded.image_root / name).exists() for name in loaded.database)
    assert len(loaded.queries) == 2 * counts["queries_per_condition"] >= 24
    assert {q.condition for q in loaded.queries} == set(CONDITIONS)
    assert set(loaded.ground_truth) == {q.name for q in loaded.queries}
    for query in loaded.queries:
        assert (loaded.image_root / query.name).exists()
        assert query.name.startswith(f"query/{query.condition}/synth/")
        assert query.camera.model == "SIMPLE_PINHOLE"
        assert read_image(loaded.image_root / query.name).shape[:2] == (
            query.camera.height,
            query.camera.width,
        )


def test_capture_times_match_daylight_and_darkness(dataset):
    loaded = load_aachen_layout(dataset, "synthetic", CONDITIONS, model="poses")
    for query in loaded.queries:
        elevation = solar_elevation(parse_utc(query.capture_time), query.latitude, query.longitude)
        assert (elevation > 5) if query.condition == "day" else (elevation < -6), (query.name, elevation)


def test_database_pairs_are_known_images_that_face_the_same_way(dataset):
    cameras = db_cameras(dataset)
    pairs = read_pairs(dataset / "3D-models" / "db_pairs.txt")
    assert len(pairs) >= len(cameras) / 4
    assert len({frozenset(p) for p in pairs}) == len(pairs)  # every unordered pair once
    for a, b in pairs:
        assert a in cameras and b in cameras and a != b
        assert np.linalg.norm(cameras[a].center - cameras[b].center) <= 30
        assert cameras[a].R[2] @ cameras[b].R[2] > np.cos(np.radians(100))  # viewing directions


TINY = GeneratorConfig(
    scene=SceneConfig(
        square_size=24.0, streets=(StreetConfig("east", 2.0, 10.0, 20.0),), facade_ppm=24.0, ground_ppm=16.0
    ),
    capture=CaptureConfig(db_images=16, queries=3),
)


def test_generation_is_deterministic_and_seeded(tmp_path):
    one = generate(tmp_path / "a", seed=0, workers=2, config=TINY)
    serial = generate(tmp_path / "b", seed=0, workers=1, config=TINY)
    other = generate(tmp_path / "c", seed=1, workers=2, config=TINY)
    assert digest(one) == digest(serial)  # the process pool cannot change a byte
    differs = {k for k, v in digest(one).items() if digest(other).get(k) != v}
    assert any(k.startswith("images_upright") for k in differs)
    assert "ground_truth/day_time_queries_poses.txt" in differs


def test_generate_again_reuses_and_refuses_a_foreign_folder(dataset, tmp_path):
    before = (dataset / "generator.json").stat().st_mtime_ns
    assert generate(dataset, scale=0.25, seed=0) == dataset
    assert (dataset / "generator.json").stat().st_mtime_ns == before
    with pytest.raises(NocvlError, match="Fix: delete"):
        generate(dataset, scale=0.25, seed=5)
    with pytest.raises(NocvlError, match="other parameters"):
        generate(dataset, scale=0.25, seed=0, config=TINY)
    (tmp_path / "junk").mkdir()
    with pytest.raises(NocvlError, match="no generator.json"):
        generate(tmp_path / "junk")
    with pytest.raises(ConfigError, match="positive"):
        generate(tmp_path / "x", scale=0)


def test_interrupted_generation_leaves_no_dataset(tmp_path, monkeypatch):
    def fail(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(generate_module, "write_reference", fail)
    with pytest.raises(KeyboardInterrupt):
        generate(tmp_path / "city", config=TINY)
    assert list(tmp_path.iterdir()) == []


def test_registry_entries_share_one_city_and_describe_the_shipped_model(data_root, dataset):
    assert SYNTHETIC.missing_files(data_root) == []
    assert DATASETS.load("synthetic_night") is SYNTHETIC_NIGHT
    night = SYNTHETIC_NIGHT.load(data_root, scale=0.25, seed=0)
    assert {q.condition for q in night.queries} == {"night"}
    both = SYNTHETIC.load(data_root, scale=0.25, seed=0)
    assert len(both.queries) == 2 * len(night.queries)
    models = dataset_folder(data_root, 0.25, 0) / "3D-models"
    assert both.reference_model == models / "synthetic"  # built by the reference-model step
    assert both.shipped_model is not None and both.shipped_model.poses == models / "poses"
    poses = pycolmap.Reconstruction(str(models / "poses"))
    assert set(both.database) == {image.name for image in poses.images.values()}


# -- geometry --------------------------------------------------------------------------


def single_quad_scene() -> tuple[Scene, list[Texture], np.ndarray]:
    """One 10 m × 6 m wall at y = 10 facing −y, black with a 0.2 m white square; returns
    the square's centre in world coordinates."""
    wall = Surface(
        "facade", np.array([-5.0, 10.0, 0.0]), np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), 10.0, 6.0
    )
    ppm = 20.0
    albedo = np.zeros((120, 200, 3), np.uint8)
    albedo[40:44, 130:134] = 255  # texel rows 40-43, columns 130-133
    centre = wall.origin + (132 / ppm) * wall.u + (6.0 - 42 / ppm) * wall.v
    scene = Scene(SceneConfig(), np.array([[-5, 0], [5, 0], [5, 10], [-5, 10]], float), [wall], [], [])
    return scene, [Texture(mip_pyramid(albedo), None, (ppm, ppm))], centre


def test_renderer_draws_a_point_where_colmap_projects_it():
    scene, textures, point = single_quad_scene()
    camera = Camera.looking(
        np.array([0.7, 1.0, 2.1]), yaw=85.0, pitch=4.0, roll=3.0, width=640, height=480, focal=520.0
    )
    radiance, geometry = render_radiance(scene, textures, camera, night=False, config=RenderConfig())
    weight = np.where(geometry.surface == 0, radiance.mean(axis=2), 0)  # the wall is black but for the square
    ys, xs = np.indices(weight.shape)
    drawn = np.array([(xs * weight).sum(), (ys * weight).sum()]) / weight.sum()
    local = camera.R @ point + camera.t
    expected = np.asarray(camera.spec().to_pycolmap().img_from_cam(local)) - 0.5  # COLMAP → pixel index
    assert np.linalg.norm(drawn - expected) < 0.25
    x, y = np.round(expected).astype(int)
    assert geometry.surface[y, x] == 0
    assert geometry.inverse_depth[y, x] == pytest.approx(1 / local[2], rel=2e-3)
    assert geometry.surface[5, 5] == -1  # the sky above the wall's top edge


def test_written_poses_agree_with_the_rendered_images(dataset):
    """SIFT matches between a day query and its most co-visible database image lie on
    the epipolar lines that the written poses and intrinsics imply."""
    config = GeneratorConfig().capture
    scene = build_scene(GeneratorConfig().scene, np.random.default_rng([0, 0]))
    database = db_cameras(dataset)
    names = sorted(database)
    views = coarse(scene, [database[n] for n in names], config)
    name, query = sorted(query_cameras(dataset, "day").items())[0]
    small = query.scaled(config.geometry_scale)
    points, ids = facade_points(scene, small, rasterize(scene, small), config.sample_points)
    best = names[
        int(
            np.argmax(
                seen_fraction(
                    points,
                    ids,
                    query.center,
                    views,
                    np.arange(len(names)),
                    config.query_view_angle,
                    config.query_scale_change,
                )
            )
        )
    ]
    sift = SiftExtractor()
    root = dataset / "images_upright"
    f0, f1 = (sift.extract([read_image(root / n, grayscale=True)])[0] for n in (name, best))
    matches, _ = MutualNNMatcher(ratio=0.8).match([(f0, f1)])[0]
    valid = np.flatnonzero(matches >= 0)
    assert len(valid) >= 50
    p0 = np.c_[f0.keypoints[valid] + 0.5, np.ones(len(valid))]  # COLMAP pixel convention
    p1 = np.c_[f1.keypoints[matches[valid]] + 0.5, np.ones(len(valid))]
    other = database[best]
    R = other.R @ query.R.T
    t = other.t - R @ query.t
    E = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ R
    F = np.linalg.inv(other.K).T @ E @ np.linalg.inv(query.K)
    line = p0 @ F.T
    distance = np.abs((p1 * line).sum(1)) / np.hypot(line[:, 0], line[:, 1])
    assert np.median(distance) < 1.0
    assert np.mean(distance < 2.0) > 0.7


# -- appearance ------------------------------------------------------------------------


def test_night_is_darker_yet_lit(dataset):
    root = dataset / "images_upright"
    day = [read_image(p, grayscale=True) for p in sorted((root / "query" / "day").rglob("*.jpg"))]
    night = [read_image(p, grayscale=True) for p in sorted((root / "query" / "night").rglob("*.jpg"))]
    ratio = np.mean([n.mean() for n in night]) / np.mean([d.mean() for d in day])
    assert 0.15 < ratio < 0.8
    assert np.mean([np.percentile(n, 99.5) for n in night]) > 150  # lamps, lit windows and signs
    assert min(n.mean() for n in night) > 5  # not black


def test_lamps_glow_and_light_facades_at_night():
    config = GeneratorConfig()
    scene = build_scene(config.scene, np.random.default_rng([0, 0]))
    textures = [Texture([np.full((8, 8, 3), 128, np.uint8)], None, (1.0, 1.0)) for _ in scene.surfaces]
    lamp = next(
        lamp.position for lamp in scene.lamps if np.abs(lamp.position[:2]).max() < 20
    )  # on the square
    inwards = -lamp[:2] / np.linalg.norm(lamp[:2])
    camera = Camera.looking(
        np.r_[lamp[:2] + 6 * inwards, 1.5],
        np.degrees(np.arctan2(-inwards[1], -inwards[0])),
        np.degrees(np.arctan2(lamp[2] - 1.5, 6)),
        0,
        320,
        240,
        250,
    )
    lit, geometry = render_radiance(scene, textures, camera, night=True, config=config.render)
    unlit_scene = Scene(scene.config, scene.outline, scene.surfaces, [], scene.db_path)
    unlit, _ = render_radiance(unlit_scene, textures, camera, night=True, config=config.render)
    x, y = np.round(camera.project(lamp[None])[0][0] - 0.5).astype(int)
    assert lit[y, x].min() > 1.0  # the lamp head is far brighter than white: it will glow
    facades = np.isin(geometry.surface, scene.facade_ids())
    assert facades.mean() > 0.2
    assert lit[facades].mean() > 5 * unlit[facades].mean()  # lamps, not ambient light, show the façades


# -- cameras ---------------------------------------------------------------------------


def yaw_pitch_roll(camera: Camera) -> tuple[float, float, float]:
    forward, right = camera.R[2], camera.R[0]
    pitch = np.degrees(np.arcsin(forward[2]))
    roll = np.degrees(np.arcsin(-right[2] / np.cos(np.radians(pitch))))
    return float(np.degrees(np.arctan2(forward[1], forward[0]))), float(pitch), float(roll)


def test_database_is_a_level_street_view_capture(dataset):
    config = GeneratorConfig().capture
    cameras = list(db_cameras(dataset).values())
    assert {(c.width, c.height, c.focal) for c in cameras} == {(*config.db_size, config.db_focal)}
    for camera in cameras:
        assert camera.center[2] == pytest.approx(config.db_height)
        _, pitch, roll = yaw_pitch_roll(camera)
        assert abs(pitch) < 1e-6 and abs(roll) < 1e-6


def test_queries_are_hand_held_off_the_database_grid(dataset):
    config = GeneratorConfig().capture
    scene = build_scene(GeneratorConfig().scene, np.random.default_rng([0, 0]))
    db_centers = np.array([c.center for c in db_cameras(dataset).values()])
    day, night = query_cameras(dataset, "day"), query_cameras(dataset, "night")
    assert [n.replace("/day/", "/night/") for n in day] == list(night)
    for (_, a), (_, b) in zip(day.items(), night.items()):
        assert np.allclose(a.R, b.R) and np.allclose(a.t, b.t, atol=1e-6)  # one pose, two renditions
    cameras = list(day.values())
    centers = np.array([c.center for c in cameras])
    assert np.all((centers[:, 2] >= 1.4) & (centers[:, 2] <= 1.8))
    assert len({(c.width, c.height) for c in cameras}) >= 2
    focal_factors = np.array([c.focal / config.db_focal for c in cameras])
    assert focal_factors.min() >= 0.8 and focal_factors.max() <= 1.3 and focal_factors.std() > 0.05
    for camera in cameras:
        _, pitch, roll = yaw_pitch_roll(camera)
        assert abs(pitch) <= 10 + 1e-6 and abs(roll) <= 5 + 1e-6
    distances = np.linalg.norm(centers[:, None, :2] - db_centers[None, :, :2], axis=2)
    assert distances.min() >= config.min_db_distance
    assert np.all(distances.min(axis=1) <= config.max_db_distance)
    assert np.all(scene.contains(centers[:, :2]))
    assert scene.wall_distance(centers[:, :2]).min() >= config.min_wall_distance


def test_a_smaller_scale_captures_less_of_the_path_equally_densely():
    config = GeneratorConfig()
    scene = build_scene(config.scene, np.random.default_rng([0, 0]))
    full = capture.db_cameras(scene, config.capture, config.capture.db_images)
    part = capture.db_cameras(scene, config.capture, config.capture.db_images // 4)
    assert len(full) == config.capture.db_images and len(part) == config.capture.db_images // 4
    assert [c.center.tolist() for c in part] == [c.center.tolist() for c in full[: len(part)]]
    step = np.linalg.norm(
        np.diff(np.array([c.center for c in full[:: config.capture.headings]]), axis=0), axis=1
    )
    assert np.median(step) < 4.5  # metres between capture positions
    finer = capture.db_cameras(scene, config.capture, 2 * config.capture.db_images)
    finer_step = np.linalg.norm(finer[config.capture.headings].center - finer[0].center)
    assert finer_step == pytest.approx(np.median(step) / 2, rel=0.05)


def test_every_query_shows_facades_a_database_image_sees_alike(dataset):
    """The benchmark's inclusion rule: some database image sees half a query's façade
    points from within 30° and at a similar distance (as registered Aachen queries are)."""
    config = GeneratorConfig().capture
    scene = build_scene(GeneratorConfig().scene, np.random.default_rng([0, 0]))
    database = list(db_cameras(dataset).values())
    views = coarse(scene, database, config)
    for query in query_cameras(dataset, "day").values():
        small = query.scaled(config.geometry_scale)
        points, ids = facade_points(scene, small, rasterize(scene, small), config.sample_points)
        seen = seen_fraction(
            points,
            ids,
            query.center,
            views,
            np.arange(len(database)),
            config.query_view_angle,
            config.query_scale_change,
        )
        assert seen.max() >= config.min_query_overlap
        loose = seen_fraction(points, ids, query.center, views, np.arange(len(database)), 90.0, 10.0)
        assert np.all(loose >= seen)


def test_a_single_capture_position_still_gets_a_query():
    config = GeneratorConfig()
    scene = build_scene(config.scene, np.random.default_rng([0, 0]))
    database = capture.db_cameras(scene, config.capture, config.capture.headings)
    queries = capture.query_cameras(
        scene, config.capture, 1, coarse(scene, database, config.capture), np.random.default_rng(0)
    )
    assert len(queries) == 1


# -- sized cities: many districts ---------------------------------------------------------


def test_an_aachen_sized_city_has_aachens_counts_at_the_default_density():
    capture_config = CaptureConfig()
    aachen = generate_module.parse_size("aachen", capture_config)
    counts = generate_module.district_counts(aachen, capture_config)
    assert sum(db for db, _ in counts) >= 6697 and sum(q for _, q in counts) == 824 + 191
    assert all(db == capture_config.db_images for db, _ in counts[:-1])  # whole districts: the v4 density
    assert counts[-1][0] % capture_config.headings == 0
    thousand = generate_module.parse_size(1000, capture_config)
    assert [db for db, _ in generate_module.district_counts(thousand, capture_config)] == [224] * 4 + [104]
    assert thousand.queries == round(50 * 1000 / 224)
    assert generate_module.parse_size("300", capture_config, queries=7).queries == 7


def test_sized_city_options_that_cannot_work_are_clear_errors(tmp_path):
    for size in (0, "big", -3):
        with pytest.raises(ConfigError, match="size must be 'aachen' or a number"):
            generate(tmp_path / "x", size=size, config=TINY)
    with pytest.raises(ConfigError, match="not both"):
        generate(tmp_path / "x", scale=0.5, size=100, config=TINY)
    with pytest.raises(ConfigError, match="goes with size=N"):
        generate(tmp_path / "x", queries=5, config=TINY)
    with pytest.raises(ConfigError, match="queries must be a whole number"):
        generate(tmp_path / "x", size=16, queries=0, config=TINY)


def test_one_district_of_a_sized_city_is_the_default_city(tmp_path):
    default = generate(tmp_path / "default", config=TINY, workers=1)
    sized = generate(
        tmp_path / "sized", size=TINY.capture.db_images, queries=TINY.capture.queries, config=TINY, workers=1
    )
    expected = {k: v for k, v in digest(default).items() if k != "generator.json"}
    assert {k: v for k, v in digest(sized).items() if k != "generator.json"} == expected
    assert info(sized)["size"] == {"database": 16, "queries": 3}


def test_a_sized_city_is_districts_apart_and_resumes_where_it_stopped(tmp_path, monkeypatch):
    rendered = generate_module.render_all
    calls = []

    def stop_at_the_second_district(*args):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        rendered(*args)

    monkeypatch.setattr(generate_module, "render_all", stop_at_the_second_district)
    with pytest.raises(KeyboardInterrupt):
        generate(tmp_path / "city", size=24, config=TINY, workers=1)
    partial = tmp_path / ".city.partial"
    assert not (tmp_path / "city").exists() and len(list((partial / "images_upright" / "db").iterdir())) == 16
    first = {p.name: p.stat().st_mtime_ns for p in (partial / "images_upright" / "db").iterdir()}
    monkeypatch.setattr(generate_module, "render_all", rendered)
    city = generate(tmp_path / "city", size=24, config=TINY, workers=1)
    assert {
        p.name: p.stat().st_mtime_ns for p in (city / "images_upright" / "db").iterdir() if p.name in first
    } == first  # the first district was not rendered again
    assert digest(city) == digest(generate(tmp_path / "straight", size=24, config=TINY, workers=1))
    assert info(city)["counts"] == {"database": 24, "queries_per_condition": 4, "districts": 2}
    cameras = db_cameras(city)
    centers = {name: camera.center for name, camera in cameras.items()}
    district = {name: int(name[3:7]) >= 16 for name in cameras}
    assert (
        min(
            np.linalg.norm(centers[a] - centers[b])
            for a in cameras
            for b in cameras
            if district[a] != district[b]
        )
        > 150
    )  # districts see nothing of each other
    for a, b in read_pairs(city / "3D-models" / "db_pairs.txt"):
        assert district[a] == district[b]
    for query in query_cameras(city, "night").values():
        assert min(np.linalg.norm(query.center - c) for c in centers.values()) <= TINY.capture.max_db_distance
