"""Hardening II: damaged COLMAP models and a full disk end a run with one line naming the file,
exit 2, and the rerun resumes (docs/reliability.md lists every probed case)."""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pycolmap
import pytest
from conftest import SMALL_CITY

from nocvl.cli import main
from nocvl.errors import InputFileError, OutOfSpaceError
from nocvl.io.atomic import atomic_path, write_text
from nocvl.io.colmap import read_reconstruction


def tiny_model() -> pycolmap.Reconstruction:
    """Three images of one pinhole camera seeing 20 points, every point in every image."""
    reconstruction = pycolmap.Reconstruction()
    reconstruction.add_camera_with_trivial_rig(pycolmap.Camera.create_from_model_id(1, 1, 500.0, 640, 480))
    points = np.random.default_rng(0).uniform(-1, 1, (20, 3)) + [0, 0, 5]
    for i in range(3):
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(), np.array([0.3 * i, 0.0, 0.0]))
        projected = [500 * (pose * p)[:2] / (pose * p)[2] + [320, 240] for p in points]
        image = pycolmap.Image(
            name=f"db/{i}.jpg",
            camera_id=1,
            image_id=i + 1,
            points2D=pycolmap.Point2DList([pycolmap.Point2D(np.asarray(xy)) for xy in projected]),
        )
        reconstruction.add_image_with_trivial_frame(image, pose)
    for j, point in enumerate(points):
        track = pycolmap.Track()
        for i in range(3):
            track.add_element(i + 1, j)
        reconstruction.add_point3D(point, track, np.array([1, 2, 3], np.uint8))
    return reconstruction


def damage(path: Path, how: str) -> None:
    data = path.read_bytes()
    if how == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif how == "last-bytes-cut":
        path.write_bytes(data[:-3])
    elif how == "empty":
        path.write_bytes(b"")
    else:  # bytes flipped every 2 % of the file, the header spared
        flipped = bytearray(data)
        for i in range(8, len(flipped), max(1, len(flipped) // 50)):
            flipped[i] ^= 0xFF
        path.write_bytes(bytes(flipped))


@pytest.mark.parametrize("how", ["truncated", "last-bytes-cut", "empty", "flipped"])
@pytest.mark.parametrize("stem", ["cameras", "images", "points3D"])
@pytest.mark.parametrize("extension", [".bin", ".txt"])
def test_a_damaged_model_file_is_one_error_naming_it(
    tmp_path: Path, extension: str, stem: str, how: str
) -> None:
    """Unguarded, pycolmap raised raw C++ errors, hung on an empty points3D.bin, crashed, or
    silently read fewer images or points; every case is now one InputFileError."""
    model = tiny_model()
    (model.write_binary if extension == ".bin" else model.write_text)(str(tmp_path))
    assert len(read_reconstruction(tmp_path).points3D) == 20  # the intact model reads
    damage(tmp_path / f"{stem}{extension}", how)
    with pytest.raises(InputFileError) as error:
        read_reconstruction(tmp_path)
    message = str(error.value)
    assert message.startswith(str(tmp_path)) and "Fix: the file is damaged" in message
    if how != "flipped":  # flipped bytes may only show as an inconsistency between the files
        assert message.startswith(str(tmp_path / f"{stem}{extension}"))


@pytest.mark.slow
def test_a_run_on_a_truncated_images_bin_names_it(small_city_root: Path, tmp_path: Path, capsys) -> None:
    from nocvl.datasets import load_dataset

    load_dataset("synthetic", small_city_root, {"scale": SMALL_CITY})  # generated once per session
    root = tmp_path / "data"
    shutil.copytree(small_city_root, root, copy_function=os.link)
    images = next(root.glob("*/3D-models/poses/images.bin"))
    images.unlink()  # a copy of its own: the session's city stays whole
    shutil.copyfile(small_city_root / images.relative_to(root), images)
    damage(images, "truncated")
    args = [
        "run",
        "--dataset",
        "synthetic",
        "--retrieval",
        "vlad",
        "--dataset-opt",
        f"scale={SMALL_CITY}",
        "--num-pairs",
        "10",
    ]
    assert main([*args, "--data-root", str(root), "--out", str(tmp_path / "out")]) == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line.startswith(f"nocvl run: error: {images}: ends inside its entries")


def test_a_full_disk_under_atomic_writes_is_one_error_and_leaves_no_partial(
    tmp_path: Path, monkeypatch
) -> None:
    destination = tmp_path / "out" / "metrics.json"
    write_text(destination, "old\n")

    def full(*_: object, **__: object) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(
        OutOfSpaceError, match=r"cannot write .*metrics\.json: No space left on device; \d+ MiB free"
    ):
        with atomic_path(destination) as temporary:
            temporary.write_text("new")
            monkeypatch.setattr(os, "replace", full)
    monkeypatch.undo()
    assert destination.read_text() == "old\n"
    assert [p.name for p in destination.parent.iterdir()] == ["metrics.json"]
    with pytest.raises(OSError, match="Permission"):  # other errors stay what they are
        with atomic_path(destination):
            raise PermissionError(errno.EACCES, "Permission denied")


def tmpfs(mount_point: Path, size: str) -> None:
    mount_point.mkdir(parents=True, exist_ok=True)
    options = f"size={size}" if not os.path.ismount(mount_point) else f"remount,size={size}"
    result = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(mount_point)], capture_output=True
    )
    if result.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here ({result.stderr.decode().strip()}): needs root")


@pytest.mark.slow
@pytest.mark.skipif(os.geteuid() != 0 or not shutil.which("mount"), reason="mounting a tmpfs needs root")
def test_a_run_that_fills_its_disk_stops_with_one_line_and_resumes_identically(
    local_run, small_city_root: Path, tmp_path: Path, capsys
) -> None:
    """--out on a 6 MiB tmpfs: the local features do not fit. One line names the file, exit 2,
    no partial file; after the disk grows the same command finishes with the results of a run
    that never ran out of space."""
    config, reference = local_run
    out = tmp_path / "full"
    tmpfs(out, "6m")
    try:
        args = [
            "run", "--dataset", "synthetic", "--retrieval", "vlad", "--dataset-opt", f"scale={SMALL_CITY}", "--num-pairs",
            str(config.num_pairs), "--data-root", str(small_city_root), "--out", str(out),
            "--pairs-dir", str(tmp_path / "pairs"),
        ]  # fmt: skip
        assert main(args) == 2
        line = capsys.readouterr().err.strip().splitlines()[-1]
        assert line.startswith("nocvl run: error: cannot write ") and "No space left on device" in line
        assert " MiB free there. Fix: free space" in line
        assert not [p for p in out.rglob("*") if p.name.endswith(".partial")]
        tmpfs(out, "512m")
        assert main(args) == 0
        run_dir = out / "synthetic" / reference.run_dir.name
        for results in sorted(reference.run_dir.glob("results_top*.txt")):
            assert (run_dir / results.name).read_bytes() == results.read_bytes()
    finally:
        subprocess.run(["umount", "-l", str(out)], capture_output=True)


NVM = (
    "NVM_V3\n\n2\ndb/1.jpg 1084.5 1 0 0 0 738.0 -6.1 -41.8 0.08 0\ndb/2.jpg 1556.9 1 0 0 0 776.1 -8.0 -18.3 0.08 0\n\n"
    "2\n769.6 14.6 19.7 64 57 51 2 0 333 980.8 247.6 1 3358 1042.9 257.4\n"
    "650.8 -2.7 -287.0 87 87 87 2 0 13334 954.9 669.2 1 14063 885.4 752.0\n"
)
TEXT_FORMATS = {  # reader, a valid file of its format
    "nvm": ("nocvl.datasets.nvm:read_nvm", NVM),
    "pairs": ("nocvl.io.text:read_pairs", "query/a.jpg db/1.jpg\nquery/a.jpg db/2.jpg\n"),
    "query list": (
        "nocvl.io.text:read_query_list",
        "query/day/a.jpg SIMPLE_RADIAL 1600 1200 1469.2 800 600 -0.035\n"
        "query/day/b.jpg SIMPLE_RADIAL 1024 768 977.4 512 384 0.047\n",
    ),
    "poses": ("nocvl.io.text:read_poses", "a.jpg 1 0 0 0 0.1 0.2 0.3\nb.jpg 1 0 0 0 0.1 0.2 0.3\n"),
    "scene toml": ("nocvl.datasets.colmap_scene:_read_description", '[database]\nimages = "mapping"\n'),
    "4x4 pose": ("nocvl.datasets.colmap_scene:read_matrix_pose", "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n"),
}


@pytest.mark.parametrize("how", ["cut mid-line", "bytes flipped", "binary", "valid"])
@pytest.mark.parametrize("kind", sorted(TEXT_FORMATS))
def test_every_text_format_is_read_or_one_error_naming_the_file(tmp_path: Path, kind: str, how: str) -> None:
    """Each text format nocvl reads, damaged three ways: a NocvlError naming the file, never
    another exception (an empty file is each consumer's check: the pairs step's, the dataset's)."""
    from nocvl.errors import NocvlError
    from nocvl.registry import load_object

    target, text = TEXT_FORMATS[kind]
    data = text.encode()
    if how == "cut mid-line":
        data = data[: data.index(b"\n", len(data) // 2) - 2]
    elif how == "bytes flipped":
        data = bytes(b ^ 0x5A if i % 7 == 3 else b for i, b in enumerate(data))
    elif how == "binary":
        data = bytes(range(256)) * 3
    path = tmp_path / f"input-{kind.replace(' ', '-')}"
    path.write_bytes(data)
    reader = load_object(target)
    if how == "valid":
        assert reader(path)
        return
    try:
        result = reader(path)
    except NocvlError as error:
        assert str(error).startswith(str(path))
        return
    # Line formats of names and numbers have no checksum: a cut after a whole field or a name
    # garbled into another name still parses. What reads is never more than the file held, and
    # the names meet their consumer's check (tests/test_hardening_data.py: pairs naming unknown
    # images); docs/reliability.md says so.
    assert how != "binary" and kind in ("pairs", "poses", "query list")
    whole = tmp_path / "whole"
    whole.write_text(text)
    assert 0 < len(result) <= len(reader(whole))


def test_hdf5s_own_report_of_a_full_disk_becomes_one_line(tmp_path: Path) -> None:
    """h5py raises an OSError without errno (or a RuntimeError) whose text is HDF5's
    multi-line report: it is recognised, and the line says what errno 28 means."""
    from nocvl.io.atomic import is_space_error

    report = "Can't synchronously write data (file write failed: time = Sun Dec 20\n, errno = 28, error message = 'x')"
    for error in (OSError(report), RuntimeError(report)):
        assert is_space_error(error)
        message = str(OutOfSpaceError(tmp_path / "f.h5", error, 0))
        assert "\n" not in message and "f.h5: No space left on device; 0 MiB free there" in message
    assert not is_space_error(RuntimeError("something else"))
