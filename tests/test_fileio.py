"""Atomic writes: nothing half-written under the final name, temporary files beside it or in a staging folder."""

from __future__ import annotations

import json

import pytest

from edm_sfm.fileio import atomic_dir, atomic_path, write_bytes, write_json


def test_atomic_path_replaces_on_success_and_keeps_the_old_file_on_failure(tmp_path):
    target = tmp_path / "out" / "a.npy"
    with atomic_path(target) as tmp:
        assert tmp.parent == target.parent and tmp.suffix == ".npy"
        tmp.write_bytes(b"one")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_bytes(b"two")
        raise RuntimeError
    assert target.read_bytes() == b"one" and sorted(p.name for p in target.parent.iterdir()) == ["a.npy"]


def test_staging_keeps_temporary_files_out_of_the_folder(tmp_path):
    staging = tmp_path / ".partial"
    write_bytes(tmp_path / "images" / "a.jpg", b"jpeg", staging)
    write_json(tmp_path / "poses.json", {"a": [1, 2]}, indent=1, staging=staging)
    assert (tmp_path / "images" / "a.jpg").read_bytes() == b"jpeg" and not any(staging.iterdir())
    assert (tmp_path / "poses.json").read_text() == json.dumps({"a": [1, 2]}, indent=1) + "\n"


def test_atomic_dir_replaces_the_whole_folder(tmp_path):
    target = tmp_path / "sparse"
    (target / "old").mkdir(parents=True)
    with atomic_dir(target, tmp_path / ".staging") as tmp:
        (tmp / "images.bin").write_bytes(b"model")
    assert sorted(p.name for p in target.iterdir()) == ["images.bin"]
    with pytest.raises(RuntimeError), atomic_dir(target) as tmp:
        (tmp / "half").write_bytes(b"")
        raise RuntimeError
    assert sorted(p.name for p in target.iterdir()) == ["images.bin"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".staging", "sparse"]
