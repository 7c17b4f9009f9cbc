"""What a re-run into the same OUT may reuse, and the lock that keeps a second run out of it.

``reconstruct`` resumes: pairs already in ``OUT/database.db`` are not matched again. That is right only if they
were matched the way this run would match them, so ``OUT/matching.json`` records the settings that decide a
pair's matches and verdict (matcher and its options, the EDM weights' digest, matching width, inlier threshold,
keypoint cell, user masks). A re-run with other settings stops before any work with a message naming what
differs; ``--overwrite`` deletes the old matches (and the dense outputs made from them) and matches again.
Panoramas removed from the input folder are removed from the database (:func:`edm_sfm.colmap.database.keep_only`).
Settings that do not change stored pairs (the pairs to match, the mapper and its options) may change freely.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from ..errors import InputError
from ..fileio import write_json

SETTINGS_FILE = "matching.json"
LOCK_FILE = ".edm-sfm.lock"
DERIVED = ("database.db", "weak_pairs", "dense")  # what --overwrite removes: the matches and what was made from them


def check_out_dir(out: Path) -> None:
    """InputError unless ``out`` is (or can be made) a writable folder whose ``sparse`` is not a file."""
    for parent in [out, *out.parents]:
        if parent.exists():
            if not parent.is_dir():
                where = "is a file" if parent == out else f"lies under the file {parent}"
                raise InputError(f"output folder {out} {where}")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise InputError(f"output folder {out}: {parent} is not writable")
            break
    if (out / "sparse").exists() and not (out / "sparse").is_dir():
        raise InputError(f"{out / 'sparse'} is a file; the model is written there (move it away)")
    if (out / "database.db").is_dir():
        raise InputError(f"{out / 'database.db'} is a folder; the database is written there (move it away)")


def file_digest(path: Path) -> str:
    """sha256 of a file's bytes (the first 16 hex digits)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()[:16]


def masks_digest(mask_dir: Path | None) -> str | None:
    """A digest of a mask folder's PNG files (names and bytes), or None without one."""
    if mask_dir is None:
        return None
    digest = hashlib.sha256()
    for path in sorted(Path(mask_dir).glob("*.png")):
        digest.update(path.name.encode() + b"\0" + file_digest(path).encode())
    return digest.hexdigest()[:16]


def matching_settings(options) -> dict:
    """The settings of a :class:`~edm_sfm.sfm.pipeline.ReconstructOptions` that decide stored pairs."""
    matcher_options = {k: str(v) for k, v in sorted(options.matcher_options.items()) if k != "device"}
    weights = matcher_options.pop("weights", None)
    return {"matcher": options.matcher, "matcher_options": matcher_options,
            "weights": file_digest(Path(weights)) if weights else None, "max_size": options.max_size,
            "max_error_px": options.max_error_px, "min_inliers": options.min_inliers,
            "cell_size": options.cell_size, "masks": masks_digest(options.mask_dir),
            "mask_nadir": options.mask_nadir, "auto_mask": options.auto_mask}


def _differences(old: dict, new: dict) -> list[str]:
    return [f"{key} {old.get(key)!r} -> {new.get(key)!r}" for key in new if old.get(key) != new.get(key)]


def reconcile(out: Path, settings: dict, overwrite: bool) -> bool:
    """Make ``out`` ready for matching with ``settings``: with no earlier matches, or the same settings, record
    them; with other settings, InputError naming the differences, or with ``overwrite`` delete the earlier
    matches and dense outputs first. Returns whether anything was deleted."""
    path, database = out / SETTINGS_FILE, out / "database.db"
    old = json.loads(path.read_text()) if path.is_file() else None  # none: a new folder, or an older edm-sfm's
    if database.exists() and old is not None and old != settings and not overwrite:
        raise InputError(f"{database} was matched with other settings ({'; '.join(_differences(old, settings))}): "
                         "re-run with --overwrite to match again, or choose another output folder")
    removed = False
    for name in DERIVED if overwrite else ():
        target = out / name
        removed = removed or target.exists()
        if target.is_dir():
            shutil.rmtree(target)
        elif target.exists():
            target.unlink()
    write_json(path, settings)
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except OSError as error:
        return error.errno == errno.EPERM  # exists, another user's
    return True


@dataclass
class OutLock:
    """``with OutLock(out):`` holds ``out/.edm-sfm.lock`` (this process's id) for the run; a second run into the
    same folder gets an InputError. A lock left by a killed run (its process is gone) is taken over."""

    out: Path

    def __enter__(self) -> OutLock:
        self.path = self.out / LOCK_FILE
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                try:
                    pid = int(self.path.read_text().strip() or 0)
                except (OSError, ValueError):
                    pid = 0
                if pid and pid != os.getpid() and _alive(pid):
                    raise InputError(f"{self.out} is in use by another edm-sfm run (process {pid}); wait for it "
                                     f"to finish, or delete {self.path} if that process is not edm-sfm") from None
                self.path.unlink(missing_ok=True)  # stale: its run was killed
                continue
            with os.fdopen(fd, "w") as f:
                f.write(str(os.getpid()))
            return self
        raise InputError(f"{self.path}: cannot take the lock of the output folder")

    def __exit__(self, *exc) -> None:
        self.path.unlink(missing_ok=True)
