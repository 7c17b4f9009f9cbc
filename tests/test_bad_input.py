"""Bad input and stale state: every case a one-line error with exit 2 before any work (and a re-run afterwards
works); resume that never mixes in work made with other settings, removed images or another run."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import cv2
import numpy as np
import pycolmap
import pytest

from edm_sfm.cli import main
from edm_sfm.dense.pipeline import depth_stem
from edm_sfm.sfm.resume import LOCK_FILE, SETTINGS_FILE


@pytest.fixture(scope="module")
def images(sample, tmp_path_factory):
    """Five of the sample's panoramas (a small, quick capture)."""
    folder = tmp_path_factory.mktemp("five")
    for name in sample["names"][:5]:
        shutil.copy(sample["out_dir"] / "images" / name, folder / name)
    return folder


QUICK = ("--matcher", "sift", "--max-size", "256", "-q")


def run(capsys, *args) -> tuple[int, list[str]]:
    """``edm-sfm ARGS`` in this process: (exit status, stderr lines)."""
    rc = main([str(a) for a in args])
    return rc, capsys.readouterr().err.strip().splitlines()


def one_line_error(capsys, *args, naming: str) -> None:
    rc, lines = run(capsys, *args)
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("edm-sfm: error: "), (rc, lines)
    assert naming in lines[0], lines[0]


def report(out) -> dict:
    return json.loads((out / "report.json").read_text())


def test_output_folder_problems_are_found_before_any_work(images, tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("x")
    one_line_error(capsys, "reconstruct", images, afile, *QUICK, naming="is a file")
    one_line_error(capsys, "reconstruct", images, afile / "out", *QUICK, naming="lies under the file")
    out = tmp_path / "out"
    out.mkdir()
    (out / "sparse").write_text("in the way")
    one_line_error(capsys, "reconstruct", images, out, *QUICK, naming="sparse")
    assert not (out / "database.db").exists()  # found before matching
    (out / "sparse").unlink()
    assert run(capsys, "reconstruct", images, out, *QUICK)[0] == 0


@pytest.mark.parametrize("flags,naming", [
    (("--cell-size", "0"), "--cell-size"), (("--max-error", "-1"), "--max-error"),
    (("--window", "3"), "--window"), (("--pairs", "sequential", "--window", "0"), "--window"),
    (("--mapper", "colmap-global", "--pose-graph-loss", "gnc"), "--pose-graph-loss"),
    (("--mapper", "colmap-incremental", "--scale-from", "camera-height=1.6"), "--scale-from"),
    (("--masks", "NOWHERE"), "no such folder"), (("--masks", "EMPTY"), "holds no"),
    (("--matcher", "edm", "--weights", "NOWHERE"), "--weights"),
    (("--scale-from", "distance=nope.jpg,pano_000.jpg,2.0"), "no panorama nope.jpg"),
])
def test_bad_options_exit_2_before_work(images, tmp_path, capsys, flags, naming):
    (tmp_path / "empty").mkdir()
    flags = [str(tmp_path / "nowhere") if f == "NOWHERE" else str(tmp_path / "empty") if f == "EMPTY" else f
             for f in flags]
    one_line_error(capsys, "reconstruct", images, tmp_path / "out", "-q", *flags, naming=naming)
    assert not (tmp_path / "out" / "database.db").exists()


def test_masks_of_another_shape_are_refused_and_of_another_resolution_used(images, tmp_path, capsys):
    masks = tmp_path / "masks"
    masks.mkdir()
    name = sorted(p.name for p in images.iterdir())[0]
    cv2.imwrite(str(masks / f"{name}.png"), np.full((100, 100), 255, np.uint8))
    one_line_error(capsys, "reconstruct", images, tmp_path / "out", *QUICK, "--masks", masks, naming="2:1")
    cv2.imwrite(str(masks / f"{name}.png"), np.full((128, 256), 255, np.uint8))  # half resolution: fine
    assert run(capsys, "reconstruct", images, tmp_path / "out", *QUICK, "--masks", masks)[0] == 0


def test_one_panorama_is_not_a_reconstruction(images, tmp_path, capsys):
    folder = tmp_path / "one"
    folder.mkdir()
    shutil.copy(next(images.iterdir()), folder)
    one_line_error(capsys, "reconstruct", folder, tmp_path / "out", *QUICK, naming="at least two")


def test_unrelated_settings_are_refused_on_resume_until_overwrite(images, tmp_path, capsys):
    out = tmp_path / "out"
    assert run(capsys, "reconstruct", images, out, *QUICK)[0] == 0
    assert json.loads((out / SETTINGS_FILE).read_text())["max_size"] == 256
    other = ("--matcher", "sift", "--max-size", "320", "-q")
    one_line_error(capsys, "reconstruct", images, out, *other, naming="max_size 256 -> 320")
    assert run(capsys, "reconstruct", images, out, *other, "--overwrite")[0] == 0
    assert report(out)["pairs"]["matched"] == 10 and report(out)["options"]["max_size"] == 320
    # what does not change stored pairs may change freely: resumed, nothing matched again
    assert run(capsys, "reconstruct", images, out, *other, "--mapper", "colmap-incremental")[0] == 0
    assert report(out)["pairs"]["matched"] == 0


def test_a_removed_panorama_leaves_the_database_and_the_model(images, tmp_path, capsys):
    folder = tmp_path / "images"
    shutil.copytree(images, folder)
    out = tmp_path / "out"
    assert run(capsys, "reconstruct", folder, out, *QUICK)[0] == 0
    gone = sorted(p.name for p in folder.iterdir())[2]
    (folder / gone).unlink()
    assert run(capsys, "reconstruct", folder, out, *QUICK)[0] == 0
    assert report(out)["images"] == 4 and gone not in report(out)["registered_images"]
    assert report(out)["pairs"]["matched"] == 0  # the other pairs were kept
    with pycolmap.Database.open(str(out / "database.db")) as db:
        names = {image.name for image in db.read_all_images()}
        assert gone not in names and len(names) == 4 and db.num_verified_image_pairs() >= 5
    assert gone not in {image.name for image in pycolmap.Reconstruction(str(out / "sparse" / "0")).images.values()}


def test_a_corrupt_database_names_its_cause_and_overwrite_recovers(images, tmp_path, capsys):
    out = tmp_path / "out"
    assert run(capsys, "reconstruct", images, out, *QUICK)[0] == 0
    (out / "database.db").write_bytes(b"this is not SQLite" * 100)
    one_line_error(capsys, "reconstruct", images, out, *QUICK, naming="not a readable COLMAP database")
    assert run(capsys, "reconstruct", images, out, *QUICK, "--overwrite")[0] == 0
    assert report(out)["registered"] == 5


def test_a_second_run_into_the_same_folder_is_refused_and_a_stale_lock_taken_over(images, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (out / LOCK_FILE).write_text(str(holder.pid))
        one_line_error(capsys, "reconstruct", images, out, *QUICK, naming="in use by another edm-sfm run")
    finally:
        holder.kill()
        holder.wait()
    assert run(capsys, "reconstruct", images, out, *QUICK)[0] == 0  # its process is gone: the lock is stale
    assert not (out / LOCK_FILE).exists()


def test_sigterm_stops_like_ctrl_c_and_the_run_resumes(images, tmp_path):
    out = tmp_path / "out"
    command = [sys.executable, "-m", "edm_sfm.cli", "reconstruct", str(images), str(out), "--matcher", "sift", "-q"]
    process = subprocess.Popen(command, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not (out / "database.db").exists() and time.time() < deadline and process.poll() is None:
        time.sleep(0.05)
    process.send_signal(signal.SIGTERM)
    _, err = process.communicate(timeout=120)
    if process.returncode == 0:
        pytest.skip("the run finished before the signal arrived")
    assert process.returncode == 130 and "Traceback" not in err and "re-run the same command" in err, err
    assert not (out / LOCK_FILE).exists()
    assert subprocess.run(command).returncode == 0
    assert report(out)["registered"] == 5


def test_match_and_dense_check_their_arguments(images, tmp_path, capsys):
    a, b = sorted(images.iterdir())[:2]
    one_line_error(capsys, "match", tmp_path / "nope.jpg", b, "--out", tmp_path / "v.png", naming="nope.jpg")
    one_line_error(capsys, "match", a, b, "--out", tmp_path / "v.xyz", naming=".png, .jpg")
    one_line_error(capsys, "match", a, b, "--out", tmp_path / "nowhere" / "v.png", naming="no folder")
    notes = tmp_path / "notes.txt"
    notes.write_text("not weights")
    one_line_error(capsys, "match", a, b, "--out", tmp_path / "v.png", "--matcher", "edm", "--weights", notes,
                   naming="not EDM weights")
    out = tmp_path / "out"
    assert run(capsys, "reconstruct", images, out, *QUICK)[0] == 0
    one_line_error(capsys, "dense", out, "--width", "7", naming="--width 7")
    one_line_error(capsys, "dense", out, "--images", tmp_path, naming="are not there")


def test_depth_files_are_named_by_the_whole_file_name():
    assert depth_stem("a.jpg") != depth_stem("a.png")
    assert os.sep not in depth_stem("room/a.jpg")


def test_the_image_cache_is_bounded_in_bytes(images):
    from edm_sfm.images import scan_folder
    from edm_sfm.sfm.pipeline import _ImageCache

    infos = scan_folder(images)
    one = _ImageCache(256).get(infos[0]).nbytes
    cache = _ImageCache(256, capacity=32, max_bytes=2 * one)
    for info in infos:
        cache.get(info)
    assert len(cache._items) == 2 and infos[-1].name in cache._items
