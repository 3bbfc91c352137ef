"""The data side of issue #15: names stay inside their roots, data files never load code,
bad dataset options and files are one-line errors, RobotCar Seasons v2 as released, and
results files whose names cannot be confused."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pycolmap
import pytest
from test_aachen import DAY_CAMERA, aachen_v11, nvm_only
from test_colmap_scene import CAMERA, camera_poses, scene_folder, write_colmap_model, write_jpeg
from test_robotcar import robotcar

from nocvl.cli import main
from nocvl.config import ComponentConfig
from nocvl.datasets.aachen import AACHEN, AACHEN_DAY
from nocvl.datasets.aachen_layout import load_aachen_layout, query_list_path
from nocvl.datasets.base import Dataset, Query, check_unique_submission_names
from nocvl.datasets.colmap_scene import load_colmap_scene
from nocvl.datasets.robotcar import CONDITIONS, ROBOTCAR, ROBOTCAR_NIGHT
from nocvl.datasets.synthetic import SYNTHETIC, dataset_folder
from nocvl.errors import ConfigError, InputFileError, MissingFileError, NocvlError, UnknownNameError
from nocvl.io.paths import resolve_inside, safe_component
from nocvl.io.text import read_pairs, write_poses
from nocvl.registry import Registry
from nocvl.retrieval import RETRIEVERS
from nocvl.retrieval.files import PairsFileRetriever
from nocvl.steps.components import LocalMatching
from nocvl.steps.reference import reconstructed_model
from nocvl.workspace import Workspace

OUTSIDE_LINE = "../../../outside/secret.jpg SIMPLE_PINHOLE 480 640 505.22 240.0 320.0\n"


# -- 1, 2: names stay inside their roots ---------------------------------------------


def outside_secret(tmp_path: Path) -> Path:
    secret = tmp_path / "outside" / "secret.jpg"
    write_jpeg(secret)
    return secret


@pytest.mark.parametrize(
    "name, why",
    [
        ("../../../outside/secret.jpg", "climbs with '..'"),
        ("/etc/passwd", "is an absolute path"),
        ("query/day/link.jpg", "passes a symlink that leads out"),
        ("query/out/secret.jpg", "passes a symlink that leads out"),
    ],
)
def test_a_query_list_line_outside_the_image_root_names_its_file_and_line(
    tmp_path: Path, name: str, why: str
) -> None:
    root = aachen_v11(tmp_path / "data")
    (root / "images_upright" / "query" / "day" / "link.jpg").symlink_to(outside_secret(tmp_path))
    (root / "images_upright" / "query" / "out").symlink_to(tmp_path / "outside", target_is_directory=True)
    queries = query_list_path(root, "day")
    queries.write_text(queries.read_text() + f"{name} SIMPLE_PINHOLE 480 640 505.22 240.0 320.0\n")
    with pytest.raises(InputFileError) as error:
        AACHEN_DAY.load(tmp_path / "data")
    message = str(error.value)
    assert message.startswith(f"{queries}:3: '{name}' {why}") and "Fix:" in message


def test_a_symlink_that_stays_inside_the_root_is_fine(tmp_path: Path) -> None:
    root = aachen_v11(tmp_path)
    images = root / "images_upright"
    (images / "query" / "day" / "alias.jpg").symlink_to(images / "db" / "1.jpg")
    queries = query_list_path(root, "day")
    queries.write_text(queries.read_text() + f"query/day/alias.jpg {DAY_CAMERA.to_line()}\n")
    assert "query/day/alias.jpg" in [q.name for q in AACHEN_DAY.load(tmp_path).queries]


def test_the_cli_refuses_the_escaping_query_line_in_one_line(tmp_path: Path, capsys) -> None:
    root = aachen_v11(tmp_path / "data")
    outside_secret(tmp_path)
    queries = query_list_path(root, "day")
    queries.write_text(queries.read_text() + OUTSIDE_LINE)
    code = main(
        [
            "run",
            "--dataset",
            "aachen_v1.1_day",
            "--retrieval",
            "vlad",
            "--data-root",
            str(tmp_path / "data"),
            "--out",
            str(tmp_path / "out"),
        ]
    )
    error = capsys.readouterr().err.strip()
    assert code == 2 and len(error.splitlines()) == 1 and f"{queries}:3:" in error
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").rglob("results_*.txt"))


def test_model_ground_truth_and_metadata_names_are_checked(tmp_path: Path) -> None:
    root = aachen_v11(tmp_path)
    truth = root / "ground_truth" / "day_time_queries_poses.txt"
    truth.parent.mkdir()
    poses = camera_poses(["query/day/nexus4/IMG_1.jpg", "../../x.jpg"])
    write_poses(truth, poses)
    with pytest.raises(InputFileError, match=rf"{truth}:2: '\.\./\.\./x\.jpg' climbs"):
        AACHEN_DAY.load(tmp_path)
    truth.unlink()
    metadata = root / "queries" / "metadata.json"
    metadata.write_text(json.dumps({"/abs/q.jpg": {"condition": "night"}}))
    with pytest.raises(InputFileError, match=rf"{metadata}: '/abs/q.jpg' is an absolute path"):
        AACHEN_DAY.load(tmp_path)
    metadata.unlink()
    write_colmap_model(root / "3D-models" / "aachen_v_1_1", camera_poses(["db/1.jpg", "../../db/x.jpg"]))
    with pytest.raises(InputFileError, match=r"images.bin: '\.\./\.\./db/x\.jpg' climbs"):
        AACHEN_DAY.load(tmp_path)


def test_nvm_names_are_checked_before_any_image_is_read(tmp_path: Path) -> None:
    root = aachen_v11(tmp_path)
    nvm_only(root)
    nvm = root / "3D-models" / "aachen_v_1_1.nvm"
    lines = nvm.read_text().splitlines()
    lines[4] = lines[4].replace("db/2.jpg", "../../../outside/secret.jpg")
    nvm.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputFileError, match=rf"{nvm}:5: '\.\./\.\./\.\./outside/secret\.jpg' climbs"):
        AACHEN.load(tmp_path)


def test_scene_file_names_stay_inside(tmp_path: Path) -> None:
    scene, _ = scene_folder(tmp_path)
    (scene / "escape.toml").write_text('name = "../../../escaped-toml"\nmodel = "sparse/0"\n')
    with pytest.raises(ConfigError, match=r"'name' in .*escape.toml '\.\./\.\./\.\./escaped-toml' cannot"):
        load_colmap_scene(str(scene / "escape.toml"), tmp_path)
    (scene / "q.txt").write_text(f"query/q0.jpg {CAMERA.to_line()}\n../q1.jpg {CAMERA.to_line()}\n")
    (scene / "list.toml").write_text('model = "sparse/0"\nqueries = "q.txt"\n')
    with pytest.raises(InputFileError, match=rf"{scene / 'q.txt'}:2: '\.\./q1\.jpg' climbs"):
        load_colmap_scene(str(scene / "list.toml"), tmp_path)
    (scene / "db.txt").write_text("db/0.jpg\n/etc/hosts\n")
    (scene / "db.toml").write_text('model = "sparse/0"\ndatabase = "db.txt"\n')
    with pytest.raises(InputFileError, match=rf"{scene / 'db.txt'}:2: '/etc/hosts' is an absolute"):
        load_colmap_scene(str(scene / "db.toml"), tmp_path)
    (scene / "folder.toml").write_text('database = "../.."\nqueries = "query"\n')
    with pytest.raises(InputFileError, match=r"folder.toml: '\.\./\.\.' climbs"):
        load_colmap_scene(str(scene / "folder.toml"), tmp_path)


def test_pairs_file_names_must_be_the_datasets(tmp_path: Path) -> None:
    pairs = tmp_path / "pairs.txt"
    pairs.write_text("q/1.jpg db/1.jpg\nq/1.jpg ../../etc/passwd\n")
    with pytest.raises(InputFileError, match=r"pairs.txt:2: '\.\./\.\./etc/passwd' is not a database image"):
        PairsFileRetriever(path=str(pairs)).pairs(["q/1.jpg"], ["db/1.jpg"], 5)


@pytest.mark.parametrize("name", ["../../../x", "a/b", "..", ".", "", "a\\b"])
def test_safe_component_refuses_what_is_not_one_folder_name(name: str) -> None:
    with pytest.raises(ConfigError, match="--run-name .* cannot be a folder name"):
        safe_component(name, "--run-name")


def test_safe_component_and_resolve_inside_keep_plain_names(tmp_path: Path) -> None:
    assert safe_component("night-run_2.v1", "--run-name") == "night-run_2.v1"
    assert resolve_inside(tmp_path, "db/1.jpg") == tmp_path.resolve() / "db" / "1.jpg"
    with pytest.raises(InputFileError, match=r"list.txt:7: '\.\./x' climbs"):
        resolve_inside(tmp_path, "../x", tmp_path / "list.txt", 7)


# -- 3: no code loading from data ---------------------------------------------------


def test_registry_imports_module_attribute_only_from_the_user() -> None:
    registry = Registry("widget", {"a": "nocvl.features.sift:SiftExtractor"}, "nocvl.no_such_group")
    with pytest.raises(UnknownNameError, match="unknown widget 'this:s'; valid widget names: a"):
        registry.load("this:s")
    typed = "nocvl.features.sift:SiftExtractor"
    assert registry.target(typed, user_supplied=True) == typed
    assert registry.load("a").__name__ == "SiftExtractor"  # registered names need no flag


def test_a_scene_file_cannot_name_code_to_import(tmp_path: Path) -> None:
    scene = tmp_path / "photos"
    for i in range(3):
        write_jpeg(scene / "mapping" / f"{i}.jpg")
    write_jpeg(scene / "query" / "q.jpg")
    toml = scene / "scene.toml"
    toml.write_text('[reconstruction]\npairs = "retrieval"\nretrieval = "this:s"\n')
    sys.modules.pop("this", None)
    dataset = load_colmap_scene(str(toml), tmp_path)  # read as data: nothing imported yet
    with pytest.raises(InputFileError) as error:  # the reconstruction step refuses it before any work
        reconstructed_model(
            dataset,
            LocalMatching.create(ComponentConfig("sift"), ComponentConfig("mnn")),
            Workspace(tmp_path / "ws"),
        )
    assert str(error.value).startswith(f"{toml}: [reconstruction] retrieval 'this:s' is not a registered")
    assert "vlad" in str(error.value) and "this" not in sys.modules
    assert not (tmp_path / "ws").exists()
    toml.write_text('[reconstruction]\npairs = "retrieval"\nretrieval = "vlad"\n')
    to_build = load_colmap_scene(str(toml), tmp_path).model_to_build
    assert to_build is not None and to_build.config.retrieval == "vlad"
    assert RETRIEVERS.target("vlad") == "nocvl.retrieval.vlad:vlad_retriever"


# -- 8: one-line errors, exit 2 -------------------------------------------------------


@pytest.mark.parametrize(
    "flag, option, message",
    [
        (
            "--dataset-opt",
            "bogus=1",
            "--dataset-opt of synthetic: unknown option(s) bogus; valid: scale (a number, default 1.0), "
            "seed (an integer, default 0)",
        ),
        ("--dataset-opt", "scale=abc", "scale='abc' is not a number"),
        ("--dataset-opt", "seed=1.5", "seed=1.5 is not an integer"),
        ("--dataset-opt", "seed=-1", "seed a non-negative integer"),
        ("--dataset-opt", "scale=1e400", "scale must be a positive number"),
        (
            "--feature-opt",
            "max_keypoint=9",
            "--feature-opt of sift: unknown option(s) max_keypoint; valid: max_keypoints (an integer, default 2048), ",
        ),
        (
            "--matcher-opt",
            "ratio=high",
            "--matcher-opt of mnn: ratio='high' is not a number or null; valid: ratio ",
        ),
        (
            "--retrieval-opt",
            "clusters=8",
            "--retrieval-opt of vlad: unknown option(s) clusters; valid: num_words (an integer, default 64), ",
        ),
        (
            "--search-opt",
            "nprob=4",
            "--search-opt: unknown option(s) nprob; valid: kind (a text, default 'flat'), ",
        ),
    ],
)
def test_bad_options_are_one_line_before_any_work(
    tmp_path: Path, capsys, flag: str, option: str, message: str
) -> None:
    code = main(
        [
            "run",
            "--dataset",
            "synthetic",
            "--features",
            "sift",
            "--matcher",
            "mnn",
            "--retrieval",
            "vlad",
            flag,
            option,
            "--data-root",
            str(tmp_path / "data"),
            "--out",
            str(tmp_path / "out"),
        ]
    )
    error = capsys.readouterr().err.strip()
    assert code == 2 and len(error.splitlines()) == 1 and message in error and flag in error
    assert not (tmp_path / "data").exists()  # nothing generated


def test_benchmark_options_are_checked_by_name_and_type(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="unknown option.*bogus; valid: model .*intrinsics .*cache_dir"):
        AACHEN.load(tmp_path, bogus=1)
    with pytest.raises(ConfigError, match=r"cameras=5 is not a text or a list of a text"):
        ROBOTCAR.load(tmp_path, cameras=5)
    robotcar(tmp_path)
    assert len(ROBOTCAR.load(tmp_path, cameras=["rear"], split="train").queries) == 2


@pytest.mark.parametrize(
    "text, problem",
    [
        ('{"query/day/nexus4/IMG_1.jpg": {"condition": "night",}}', r"metadata.json:1: is not valid JSON"),
        ('["query/day/nexus4/IMG_1.jpg"]', "is not an object of objects"),
        ('{"query/day/nexus4/IMG_1.jpg": {"latitude": "north"}}', "has latitude = 'north'"),
    ],
)
def test_malformed_metadata_json(tmp_path: Path, text: str, problem: str) -> None:
    root = aachen_v11(tmp_path)
    (root / "queries" / "metadata.json").write_text(text)
    with pytest.raises(InputFileError, match=problem):
        AACHEN_DAY.load(tmp_path)


def test_the_whole_3d_models_folder_removed(tmp_path: Path) -> None:
    import shutil

    from nocvl.datasets.synthetic.generate import GeneratorConfig, description
    from nocvl.io.atomic import write_json

    root = aachen_v11(tmp_path)
    shutil.rmtree(root / "3D-models")
    with pytest.raises(MissingFileError, match="3D-models"):
        load_aachen_layout(root, "aachen", ("day",), "aachen_v_1_1")
    with pytest.raises(MissingFileError, match="3D-models"):
        AACHEN.load(tmp_path)
    generated = dataset_folder(tmp_path / "synthetic", 1.0, 0)  # a generated city whose models were deleted
    generated.mkdir(parents=True)
    write_json(generated / "generator.json", description(GeneratorConfig(), 1.0, 0))
    with pytest.raises(MissingFileError, match=rf"{generated / '3D-models' / 'poses'}.*delete {generated}"):
        SYNTHETIC.load(tmp_path / "synthetic")


def test_text_files_that_are_not_utf8_name_their_line(tmp_path: Path) -> None:
    pairs = tmp_path / "pairs.txt"
    pairs.write_bytes(b"q/1.jpg db/1.jpg\nq/\xe9t\xe9.jpg db/1.jpg\n")
    with pytest.raises(InputFileError, match=r"pairs.txt:2: is not UTF-8 text"):
        read_pairs(pairs)
    with pytest.raises(InputFileError, match=r"pairs.txt:2: is not UTF-8 text"):
        PairsFileRetriever(path=str(pairs))
    with pytest.raises(InputFileError, match="is a folder"):
        read_pairs(tmp_path)
    toml = tmp_path / "scene.toml"
    toml.write_bytes(b'name = "caf\xe9"\n')
    with pytest.raises(InputFileError, match="scene.toml: cannot parse"):
        load_colmap_scene(str(toml), tmp_path)


def test_an_empty_pairs_file_is_an_error(tmp_path: Path) -> None:
    pairs = tmp_path / "pairs.txt"
    pairs.write_text("# only a comment\n\n")
    with pytest.raises(InputFileError, match=rf"{pairs}: holds no pairs"):
        PairsFileRetriever(path=str(pairs))


@pytest.mark.parametrize(
    "table, problem",
    [
        (
            'pairs = "retrieval"\nnum_pair = 5',
            r"\[reconstruction\]: unknown option\(s\) num_pair; valid: pairs",
        ),
        ('num_pairs = "many"', r"num_pairs='many' is not an integer"),
        ('pairs = "everything"', r"unknown reconstruction pairs 'everything'"),
    ],
)
def test_bad_reconstruction_tables_name_the_file(tmp_path: Path, table: str, problem: str) -> None:
    scene = tmp_path / "photos"
    write_jpeg(scene / "mapping" / "0.jpg")
    write_jpeg(scene / "query" / "q.jpg")
    (scene / "scene.toml").write_text(f"[reconstruction]\n{table}\n")
    with pytest.raises(NocvlError, match=rf"scene.toml.*{problem}"):
        load_colmap_scene(str(scene / "scene.toml"), tmp_path)


# -- 12: RobotCar Seasons v2 as released -----------------------------------------------


def test_the_released_test_list_names_rear_timestamp_png(tmp_path: Path) -> None:
    root, _ = robotcar(tmp_path)
    (root / "robotcar_v2_test.txt").write_text("rear/201.png\nrear/300.png\n")
    test = ROBOTCAR.load(tmp_path, split="test")
    assert [q.name for q in test.queries] == ["night/rear/201.jpg", "night-rain/rear/300.jpg"]


def test_a_partial_download_with_only_the_chosen_conditions(tmp_path: Path) -> None:
    import shutil

    root, _ = robotcar(tmp_path)
    for condition in CONDITIONS:
        if condition != "night":
            shutil.rmtree(root / "images" / condition)
    dataset = ROBOTCAR.load(tmp_path, conditions=["night"])
    assert dataset.conditions == ["night"] and len(dataset.queries) == 3
    assert ROBOTCAR_NIGHT.load(tmp_path, conditions="night").conditions == ["night"]
    with pytest.raises(MissingFileError, match="night-rain"):
        ROBOTCAR_NIGHT.load(tmp_path)


def test_robotcar_nvm_keypoints_are_colmap_pixels(tmp_path: Path) -> None:
    """COLMAP wrote all.nvm: its keypoints are pixels from the corner, on their projections
    (read as centre-relative they moved by the principal point, many out of the image)."""
    robotcar(tmp_path)
    model = pycolmap.Reconstruction(str(ROBOTCAR_NIGHT.load(tmp_path).reference_model))
    checked = 0
    for image in model.images.values():
        camera = model.cameras[image.camera_id]
        for point2D in image.points2D:
            expected = camera.img_from_cam(image.cam_from_world() * model.points3D[point2D.point3D_id].xyz)
            assert np.allclose(point2D.xy, expected, atol=1e-6)
            assert 0 <= point2D.xy[0] < camera.width and 0 <= point2D.xy[1] < camera.height
            checked += 1
    assert checked > 0


def test_aachen_nvm_measurements_are_relative_to_the_principal_point(tmp_path: Path) -> None:
    root = aachen_v11(tmp_path)
    nvm_only(root)  # every measurement is written as (1.5, -2.5)
    model = pycolmap.Reconstruction(str(AACHEN.load(tmp_path).reference_model))
    for image in model.images.values():
        camera = model.cameras[image.camera_id]
        cx, cy = camera.principal_point_x, camera.principal_point_y
        assert all(np.allclose(p.xy, [cx + 1.5, cy - 2.5]) for p in image.points2D)


# -- 13: unambiguous results names --------------------------------------------------


def synthetic_like(tmp_path: Path) -> Path:
    root = aachen_v11(tmp_path, day=["query/day/synth/q0000.jpg"], night=["query/night/synth/q0000.jpg"])
    return root


def test_a_dataset_without_a_server_writes_full_query_names(tmp_path: Path) -> None:
    dataset = load_aachen_layout(synthetic_like(tmp_path), "synthetic", ("day", "night"), "aachen_v_1_1")
    assert [dataset.submission_name(q.name) for q in dataset.queries] == [
        "query/day/synth/q0000.jpg",
        "query/night/synth/q0000.jpg",
    ]


def test_aachen_keeps_basenames_and_refuses_a_repeated_one(tmp_path: Path) -> None:
    aachen_v11(tmp_path / "a")
    assert AACHEN.load(tmp_path / "a").submission_name("query/day/nexus4/IMG_1.jpg") == "IMG_1.jpg"
    synthetic_like(tmp_path / "b")
    with pytest.raises(
        NocvlError,
        match=r"'query/day/synth/q0000.jpg' and 'query/night/synth/q0000.jpg' .*"
        r"would both be 'q0000.jpg'",
    ):
        AACHEN.load(tmp_path / "b")


def test_check_unique_submission_names_directly(tmp_path: Path) -> None:
    queries = (Query("a/x.jpg", CAMERA), Query("b/x.jpg", CAMERA))
    dataset = Dataset("d", tmp_path, ("db/1.jpg",), queries, tmp_path)
    check_unique_submission_names(dataset)
    with pytest.raises(NocvlError, match="would both be 'x.jpg'"):
        Dataset("d", tmp_path, ("db/1.jpg",), queries, tmp_path, submission_name=lambda n: n.split("/")[-1])
