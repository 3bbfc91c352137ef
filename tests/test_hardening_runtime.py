"""Runtime hardening (issue 15): locks on an output root, corrupt cache files, image stats in
the cache identity and the up-front image check, SIGTERM, the umask, clean message lines
and scratch folders. Each test reproduces one finding of the issue on generated data."""

from __future__ import annotations

import itertools
import multiprocessing
import os
import signal
import stat
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import cv2
import numpy as np
import pycolmap
import pytest
from scene_helpers import Scene
from tqdm import tqdm

from nocvl.errors import MissingFileError, NocvlError
from nocvl.images import check_images, image_fingerprint, image_stats
from nocvl.io.atomic import atomic_dir, atomic_path, clean_scratch, write_json, write_text
from nocvl.io.colmap import write_model
from nocvl.io.console import say, say_last
from nocvl.io.h5 import (
    GLOBAL_DESCRIPTOR,
    KEYPOINTS,
    MATCHES,
    ResumableH5Writer,
    UnreadableFileError,
    open_for_reading,
    stored_keys,
)
from nocvl.io.lock import LOCK_NAME, LockedError, output_lock
from nocvl.sfm.model import cached_model_usable

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def console_logging():
    """Warnings reach stderr as the CLI sets them up (not only when an earlier test ran the CLI)."""
    from nocvl.log import configure_logging

    configure_logging(0)


FORK = multiprocessing.get_context("fork")


def half_size(path: Path) -> None:
    os.truncate(path, path.stat().st_size // 2)


def corrupt_copies(path: Path) -> list[Path]:
    return sorted(path.parent.glob(f"{path.name}.corrupt-*"))


# -- finding 4: a lock per output root -------------------------------------------------------


def hold_lock(root: Path, acquired, seconds: float, log: Path) -> None:
    with output_lock(root):
        acquired.set()
        time.sleep(seconds)
        log.write_text(f"{time.time()!r}\n")


def hold_lock_and_die(root: Path, acquired) -> None:
    with output_lock(root):
        acquired.set()
        time.sleep(60)


def test_second_run_waits_for_the_first_with_one_message(tmp_path, capsys):
    acquired, log = FORK.Event(), tmp_path / "first-done"
    first = FORK.Process(target=hold_lock, args=(tmp_path, acquired, 1.0, log))
    first.start()
    assert acquired.wait(30)
    with output_lock(tmp_path):
        entered = time.time()
    first.join(30)
    assert first.exitcode == 0
    assert entered >= float(log.read_text())  # the second run's work began after the first's ended
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and f"pid {first.pid}" in lines[0] and str(tmp_path) in lines[0], lines


def test_second_run_refuses_in_one_line_when_told_not_to_wait(tmp_path):
    acquired, log = FORK.Event(), tmp_path / "first-done"
    first = FORK.Process(target=hold_lock, args=(tmp_path, acquired, 1.0, log))
    first.start()
    assert acquired.wait(30)
    with pytest.raises(LockedError, match=f"pid {first.pid}") as refused:
        with output_lock(tmp_path, wait=False):
            pass
    assert "\n" not in str(refused.value) and "Fix:" in str(refused.value)
    first.join(30)
    with output_lock(tmp_path, wait=False):  # free again once the first run has finished
        pass


def test_a_killed_run_leaves_no_stale_lock(tmp_path):
    acquired = FORK.Event()
    victim = FORK.Process(target=hold_lock_and_die, args=(tmp_path, acquired))
    victim.start()
    assert acquired.wait(30)
    os.kill(victim.pid, signal.SIGKILL)
    victim.join(30)
    assert (tmp_path / LOCK_NAME).exists()
    with output_lock(tmp_path, wait=False):  # the kernel released the dead process's lock
        pass


def test_nested_locks_of_one_process_do_not_deadlock(tmp_path):
    with output_lock(tmp_path, wait=False), output_lock(tmp_path, wait=False):
        pass
    with output_lock(tmp_path, wait=False):  # and the outer exit released it
        pass


def write_items_under_lock(root: Path, worker: int) -> None:
    """What two identical runs do to one cache file: the same items, small shards, then a merge."""
    with output_lock(root):
        with ResumableH5Writer(root / "features.h5", KEYPOINTS, shard_size=3) as writer:
            done = writer.done()
            for i in range(20):
                if f"image{i}" not in done:
                    writer.add(f"image{i}", {KEYPOINTS: np.full((4, 2), worker, np.float32)})


def test_two_identical_runs_on_one_root_both_finish(tmp_path):
    workers = [FORK.Process(target=write_items_under_lock, args=(tmp_path, i)) for i in range(2)]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join(60)
    assert [worker.exitcode for worker in workers] == [0, 0]
    assert stored_keys(tmp_path / "features.h5", KEYPOINTS) == {f"image{i}" for i in range(20)}
    assert not (tmp_path / "features.h5.shards").exists()


# -- finding 5: corrupt cache files -------------------------------------------------------


@pytest.mark.parametrize("leaf", [KEYPOINTS, MATCHES, GLOBAL_DESCRIPTOR])
def test_a_truncated_cache_file_is_set_aside_and_recomputed(tmp_path, capsys, leaf):
    path = tmp_path / "cache.h5"
    with ResumableH5Writer(path, leaf) as writer:
        for i in range(10):
            writer.add(f"db/{i}.jpg", {leaf: np.arange(2000, dtype=np.float32)})
    half_size(path)
    with ResumableH5Writer(path, leaf) as writer:
        assert writer.done() == set()  # counted as absent: everything is recomputed
        for i in range(10):
            writer.add(f"db/{i}.jpg", {leaf: np.arange(2000, dtype=np.float32)})
    assert stored_keys(path, leaf) == {f"db/{i}.jpg" for i in range(10)}
    [moved] = corrupt_copies(path)
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and str(path) in lines[0] and moved.name in lines[0], lines


def test_a_truncated_shard_of_an_interrupted_run_is_set_aside(tmp_path, capsys):
    path = tmp_path / "matches.h5"
    with pytest.raises(KeyboardInterrupt):
        with ResumableH5Writer(path, MATCHES, shard_size=2) as writer:
            for i in range(4):
                writer.add(f"pair{i}", {MATCHES: np.arange(500, dtype=np.int32)})
            raise KeyboardInterrupt
    shards = sorted((tmp_path / "matches.h5.shards").glob("*.h5"))
    assert len(shards) == 2
    half_size(shards[0])
    writer = ResumableH5Writer(path, MATCHES, shard_size=2)
    assert writer.done() == {"pair2", "pair3"}  # the intact shard still counts
    assert corrupt_copies(shards[0]) and str(shards[0]) in capsys.readouterr().err


def test_a_users_unreadable_h5_is_one_error_naming_it_and_stays_in_place(tmp_path):
    from nocvl.retrieval.files import DescriptorsRetriever

    path = tmp_path / "my-descriptors.h5"
    with ResumableH5Writer(path, GLOBAL_DESCRIPTOR) as writer:
        for i in range(10):
            writer.add(f"db/{i}.jpg", {GLOBAL_DESCRIPTOR: np.ones(1024, np.float32)})
    half_size(path)
    with pytest.raises(UnreadableFileError, match=str(path)) as error:
        DescriptorsRetriever(path=str(path))
    assert "\n" not in str(error.value) and "Fix:" in str(error.value)
    assert path.exists() and not corrupt_copies(path)
    with pytest.raises(MissingFileError):
        open_for_reading(tmp_path / "absent.h5", "global descriptors")


def small_model() -> pycolmap.Reconstruction:
    """The helper scene's five posed images and 50 of its 3-D points (without tracks)."""
    scene = Scene()
    model = scene.reference()
    for point in scene.points[:50]:
        model.add_point3D(point, pycolmap.Track(), np.zeros(3, np.uint8))
    return model


def test_a_damaged_cached_model_is_set_aside_and_rebuilt(tmp_path, capsys):
    folder = tmp_path / "reference-sift-mnn-0123"
    write_model(small_model(), folder)
    assert cached_model_usable(folder)
    loaded = pycolmap.Reconstruction(str(folder))
    assert loaded.num_points3D() == 50 and capsys.readouterr().err == ""
    half_size(folder / "points3D.bin")  # pycolmap itself loops forever on this file
    assert not cached_model_usable(folder)
    [moved] = corrupt_copies(folder)
    assert not folder.exists() and (moved / "points3D.bin").exists()
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and str(folder) in lines[0] and "points3D.bin" in lines[0], lines
    assert not cached_model_usable(folder)  # absent: nothing to warn about
    assert capsys.readouterr().err == ""


def test_a_cached_model_without_checksums_is_not_trusted(tmp_path, capsys):
    folder = tmp_path / "reference"
    folder.mkdir()
    small_model().write_binary(str(folder))  # as nocvl before the checksums wrote it
    assert not cached_model_usable(folder)
    assert corrupt_copies(folder) and "nocvl-checksums.json" in capsys.readouterr().err


# -- finding 6: image content in the cache identity; finding 11: images checked up front --------


def write_images(root: Path, count: int = 3) -> list[str]:
    rng = np.random.default_rng(0)
    names = []
    for i in range(count):
        name = f"db/{i}.jpg"
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(root / name), rng.integers(0, 256, (40, 60, 3), dtype=np.uint8))
        names.append(name)
    return names


def test_replacing_an_image_changes_the_fingerprint_and_names_the_image(tmp_path):
    names = write_images(tmp_path)
    before, stats = image_fingerprint(tmp_path, names), image_stats(tmp_path, names)
    assert image_fingerprint(tmp_path, names[::-1]) == before  # order does not matter
    cv2.imwrite(str(tmp_path / names[1]), np.zeros((40, 60, 3), np.uint8))  # other content, same name
    assert image_fingerprint(tmp_path, names) != before
    changed = [name for name, value in image_stats(tmp_path, names).items() if stats[name] != value]
    assert changed == [names[1]]
    with pytest.raises(MissingFileError, match="db/9.jpg"):
        image_stats(tmp_path, [*names, "db/9.jpg"])


def test_missing_and_undecodable_images_are_one_error_before_any_work(tmp_path):
    names = write_images(tmp_path)
    check_images(tmp_path, names)
    (tmp_path / "db/text.jpg").write_text("not an image")
    (tmp_path / "db/empty.png").write_bytes(b"")
    bad = ["db/missing.jpg", "db/text.jpg", "db/empty.png"]
    with pytest.raises(NocvlError) as error:
        check_images(tmp_path, [*names, *bad])
    message = str(error.value)
    assert "\n" not in message and message.startswith(f"3 of {len(names) + 3} images")
    assert all(str(tmp_path / name) in message for name in bad)
    with pytest.raises(NocvlError, match=r"and 1 more"):
        check_images(tmp_path, [*names, *bad], shown=2)


# -- finding 7: SIGTERM is handled like Ctrl-C ------------------------------------------------

SLOW_COMMAND = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    import numpy as np

    def add_arguments(parser):
        parser.add_argument("output", type=Path)

    def run(args):
        import pycolmap  # its import installs glog's SIGTERM handler (a stack dump)
        from tqdm import tqdm
        from nocvl.io.h5 import ResumableH5Writer
        with ResumableH5Writer(args.output, "keypoints", shard_size=1000) as writer:
            for i in tqdm(range(100000), desc="slow step"):
                writer.add(f"image{i}", {"keypoints": np.zeros((3, 2), np.float32)})
                if i == 5:
                    Path(str(args.output) + ".started").touch()
                time.sleep(0.002)
        return 0
""")
MAIN = (
    "import sys; sys.path.insert(0, sys.argv[1]); from nocvl import cli; "
    "cli.COMMANDS = {'slow': ('slow_command', 'a step that takes long')}; "
    "sys.exit(cli.main(['slow', sys.argv[2]]))"
)


@pytest.mark.parametrize(
    "signum, code, word", [(signal.SIGTERM, 143, "terminated"), (signal.SIGINT, 130, "interrupted")]
)
def test_sigterm_flushes_and_exits_with_one_line(tmp_path, signum, code, word):
    (tmp_path / "slow_command.py").write_text(SLOW_COMMAND)
    output = tmp_path / "features.h5"
    process = subprocess.Popen(
        [sys.executable, "-c", MAIN, str(tmp_path), str(output)],
        cwd=REPO,
        env={**os.environ, "PYTHONPATH": str(REPO)},
        stderr=subprocess.PIPE,
        text=True,
        # a test run started in the background (`cmd &`) inherits an ignored SIGINT, and
        # Python then installs no KeyboardInterrupt handler: give the child the default back
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.time() + 60
    while not Path(f"{output}.started").exists() and process.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    process.send_signal(signum)
    _, err = process.communicate(timeout=60)
    assert process.returncode == code, err
    assert "***" not in err and "stack trace" not in err and "Traceback" not in err, err
    line = f"nocvl slow: {word}"
    assert err.count(line) == 1 and err.split("\n")[-2].startswith(line), err  # a line of its own, last
    assert len(stored_keys(next((tmp_path / "features.h5.shards").glob("*.h5")), "keypoints")) > 5


# -- finding 10: output files follow the umask ---------------------------------------------


@pytest.mark.parametrize("umask", [0o022, 0o027])
def test_outputs_get_the_umask_permissions(tmp_path, umask):
    previous = os.umask(umask)
    try:
        write_text(tmp_path / "results.txt", "q.jpg 1 0 0 0 0 0 0\n")
        write_json(tmp_path / "metrics.json", {"a": 1})
        with atomic_path(tmp_path / "index.html") as temporary:
            temporary.write_text("<html></html>")
        with ResumableH5Writer(tmp_path / "features.h5", KEYPOINTS) as writer:
            writer.add("a.jpg", {KEYPOINTS: np.zeros((1, 2), np.float32)})
        with atomic_dir(tmp_path / "report") as folder:
            (folder / "thumb.jpg").write_bytes(b"x")
        write_model(small_model(), tmp_path / "model")
    finally:
        os.umask(previous)
    files = [
        "results.txt",
        "metrics.json",
        "index.html",
        "features.h5",
        "report/thumb.jpg",
        "model/points3D.bin",
        "model/nocvl-checksums.json",
    ]
    for name in files:
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o666 & ~umask, name
    for name in ["report", "model"]:
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o777 & ~umask, name


# -- finding 11: messages on a fresh line; scratch folders under the cache -----------------------


def test_messages_never_land_on_a_progress_bar_line(capsys):
    for leave in (False, True):
        bar = tqdm(total=10, desc="features", file=sys.stderr, leave=leave)
        bar.update(3)
        say("warning: mid-step")
        bar.update(3)
        say_last("nocvl run: error: last")
        err = capsys.readouterr().err
        assert "warning: mid-step\n" in err and err.endswith("nocvl run: error: last\n")
        for message in ("warning: mid-step", "nocvl run: error: last"):
            before = err[: err.index(message)]
            assert before == "" or before[-1] in "\r\n", repr(err)  # starts at the line's beginning
        assert not err.split("nocvl run: error: last")[1].strip()  # no bar redrawn after the last line
        assert bar not in getattr(tqdm, "_instances", ())


def test_triangulation_works_under_the_given_scratch_folder(tmp_path, monkeypatch):
    from nocvl.matching.mnn import MutualNNMatcher
    from nocvl.sfm import triangulate
    from nocvl.steps.matches import match_pairs

    scene = Scene()
    features, matches, scratch = tmp_path / "features.h5", tmp_path / "matches.h5", tmp_path / "cache" / "tmp"
    scene.write_features(features)
    pairs = list(itertools.combinations(sorted(scene.db_poses), 2))
    match_pairs(MutualNNMatcher(ratio=None), features, pairs, matches)
    seen: list[list[str]] = []
    original = pycolmap.triangulate_points

    def recording(*args, **kwargs):
        seen.append([path.name for path in scratch.iterdir()])
        return original(*args, **kwargs)

    monkeypatch.setattr(triangulate.pycolmap, "triangulate_points", recording)
    model = triangulate.triangulate_reference(
        scene.reference(), tmp_path, features, matches, pairs, tmp_path / "model", scratch=scratch
    )
    assert model.num_points3D() > 0
    assert len(seen) == 1 and len(seen[0]) == 1 and seen[0][0].startswith("nocvl-triangulation-")
    assert list(scratch.iterdir()) == []  # removed on success


def test_clean_scratch_removes_what_a_killed_run_left(tmp_path):
    scratch = tmp_path / "cache" / "tmp"
    (scratch / "nocvl-triangulation-abc" / "model").mkdir(parents=True)
    (scratch / "nocvl-triangulation-abc" / "database.db").write_bytes(b"x")
    (scratch / "stray.txt").write_text("x")
    clean_scratch(scratch)
    assert scratch.is_dir() and list(scratch.iterdir()) == []
    clean_scratch(tmp_path / "absent")  # nothing to clean is fine


def test_an_output_root_that_cannot_be_created_is_one_error(tmp_path):
    (tmp_path / "a-file").write_text("")
    with pytest.raises(NocvlError, match=f"{tmp_path / 'a-file'}.*Fix:"):
        with output_lock(tmp_path / "a-file" / "out"):
            pass
