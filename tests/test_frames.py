"""``edm-sfm frames``: keyframes of a rendered 360° walk (with a pause, a fast turn in place and 30 % of the frames
motion-blurred) against its true camera path."""

import json
import math
import subprocess
import sys

import cv2
import numpy as np
import pytest

from edm_sfm.cli import main
from edm_sfm.data.video import evaluate_keyframes, make_walk_video, walk_poses
from edm_sfm.frames import FrameOptions, rotation_free_parallax
from edm_sfm.sphere import look_rotation, unit


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    """The default walk (142 frames at 256 x 128, 10 fps): ``make_walk_video``'s truth."""
    return make_walk_video(tmp_path_factory.mktemp("video") / "walk.mp4")


def run_frames(*args, capsys=None):
    rc = main(["frames", *map(str, args), "-q"])
    return rc, (capsys.readouterr() if capsys else None)


def listed(out):
    doc = json.loads((out / "frames.json").read_text())
    assert doc["complete"] and doc["format"] == "edm-sfm frames"
    on_disk = sorted(p.name for p in (out / "images").iterdir())
    assert on_disk == sorted(f["file"].split("/")[-1] for f in doc["frames"])
    return doc


@pytest.fixture(scope="module")
def default_run(walk, tmp_path_factory):
    out = tmp_path_factory.mktemp("frames") / "out"
    assert run_frames(walk["video"], out)[0] == 0
    doc = listed(out)
    return doc, evaluate_keyframes(doc, walk)


def test_the_walk_has_a_pause_a_turn_and_blur(walk):
    kind = np.array(walk["kind"])
    assert (kind == "pause").sum() >= 10 and (kind == "turn").sum() >= 10
    assert 0.2 < np.mean(walk["blurred"]) < 0.4
    assert walk["distance"][-1] > 5.0


def test_kept_frames_are_evenly_spaced_in_distance_walked(default_run):
    doc, score = default_run
    assert 10 <= score["kept"] <= 25, score
    assert score["gap_cv"] <= 0.5, score
    assert min(score["gaps_m"]) >= 0.15, score  # no two kept frames from one spot (a pause, a turn)
    names = [f["file"] for f in doc["frames"]]
    assert names == sorted(names) and [f["index"] for f in doc["frames"]] == sorted(f["index"] for f in doc["frames"])
    assert all(f["motion"] > 0.5 * doc["options"]["min_parallax"] for f in doc["frames"][1:])


def test_no_blurred_frame_kept_where_a_sharp_one_is_in_its_window(default_run, walk):
    doc, score = default_run
    assert score["blurred_with_sharp_in_window"] == 0, doc["frames"]
    assert score["blurred_kept"] <= 2, score  # 30 % of the frames are blurred
    assert np.mean([f["window"][1] - f["window"][0] + 1 for f in doc["frames"]]) >= 2.5  # windows to choose from


def test_a_pause_gives_no_extra_frames_and_a_turn_none_or_one(default_run):
    _, score = default_run
    assert score["in_pause"] <= 1 and score["in_turn"] <= 1, score


def test_rotation_is_removed_from_the_parallax():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(300, 3)) * 3.0
    R = look_rotation(0.8, 0.1, 0.05)
    still = unit(points)
    assert rotation_free_parallax(still, still @ R.T) < 1e-6
    moved = unit(points - np.array([0.2, 0.0, 0.1])) @ R.T
    assert rotation_free_parallax(still, moved) > 1.0


def test_every_keeps_the_sharpest_frame_of_each_interval(walk, tmp_path):
    out = tmp_path / "every"
    assert run_frames(walk["video"], out, "--every", 1.0)[0] == 0
    doc = listed(out)
    n = len(walk["kind"])
    assert [f["index"] // 10 for f in doc["frames"]] == list(range(math.ceil(n / 10)))  # 10 fps: 1 s = 10 frames
    assert [f["window"] for f in doc["frames"]] == [[10 * k, min(10 * k + 9, n - 1)] for k in range(len(doc["frames"]))]
    assert evaluate_keyframes(doc, walk)["blurred_with_sharp_in_window"] == 0
    assert all(abs(f["timestamp_s"] - f["index"] / 10) < 1e-3 for f in doc["frames"])


def test_max_frames_caps_and_spreads(walk, default_run, tmp_path):
    out = tmp_path / "capped"
    assert run_frames(walk["video"], out, "--max-frames", 5)[0] == 0
    doc = listed(out)
    full = [f["index"] for f in default_run[0]["frames"]]
    kept = [f["index"] for f in doc["frames"]]
    assert len(kept) == 5 and kept[0] == full[0] and kept[-1] == full[-1] and set(kept) <= set(full)


def test_rerun_replaces_its_frames_and_foreign_folders_are_refused(walk, tmp_path, capsys):
    out = tmp_path / "again"
    assert run_frames(walk["video"], out, "--every", 5.0)[0] == 0
    assert len(listed(out)["frames"]) == 3
    (out / "images" / "frame_999999.jpg").write_bytes(b"written by an interrupted run, not yet listed")
    assert run_frames(walk["video"], out, "--every", 7.0)[0] == 0  # no frame of the first run is left
    assert [f["index"] // 70 for f in listed(out)["frames"]] == [0, 1, 2]
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    rc, captured = run_frames(walk["video"], foreign, "--every", 5.0, capsys=capsys)
    assert rc == 2 and "--overwrite" in captured.err and not (foreign / "images").exists()
    assert run_frames(walk["video"], foreign, "--every", 5.0, "--overwrite")[0] == 0
    assert (foreign / "notes.txt").exists() and len(listed(foreign)["frames"]) == 3


def test_cli_defaults_are_the_library_defaults():
    from edm_sfm.cli import frames as cli_frames

    assert (cli_frames.MIN_PARALLAX, cli_frames.WINDOW, cli_frames.QUALITY) == (
        FrameOptions().min_parallax, FrameOptions().window, FrameOptions().quality)


@pytest.mark.parametrize("bad", ["not_a_video", "not_2_to_1", "missing", "bad_option"])
def test_bad_input_is_one_line_and_exit_2(tmp_path, bad):
    video = tmp_path / "clip.mp4"
    extra = []
    if bad == "not_a_video":
        video.write_text("not a video")
    elif bad == "not_2_to_1":
        video = tmp_path / "clip.avi"
        writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (200, 128))
        for _ in range(3):
            writer.write(np.full((128, 200, 3), 128, np.uint8))
        writer.release()
    elif bad == "bad_option":
        writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (128, 64))
        writer.write(np.full((64, 128, 3), 128, np.uint8))
        writer.release()
        extra = ["--window", "0.5"]
    result = subprocess.run([sys.executable, "-m", "edm_sfm.cli", "frames", str(video), str(tmp_path / "out"), *extra],
                            capture_output=True, text=True)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("edm-sfm: error: "), result.stderr
    assert not (tmp_path / "out").exists()


def test_walk_poses_follow_the_schedule():
    poses = walk_poses((("walk", 4), ("pause", 3), ("turn", 2)), step_m=0.1)
    assert np.allclose(poses["distance"], [0.1, 0.2, 0.3, 0.4, 0.4, 0.4, 0.4, 0.4, 0.4])
    assert np.allclose(poses["centre"][3:], poses["centre"][3])
    assert abs(abs(poses["yaw"][-1] - poses["yaw"][6]) - math.pi) < 1e-9
