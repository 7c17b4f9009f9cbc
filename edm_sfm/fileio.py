"""Atomic file writes (a long job interrupted at any moment never leaves a half-written output) and safe
file names."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator


def _usual_permissions(path: str | Path, mode: int) -> None:
    """``mode`` less the umask (mkstemp and mkdtemp make 0600 / 0700; outputs get the usual permissions)."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, mode & ~umask)


@contextmanager
def atomic_path(path: str | Path, staging: str | Path | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` (or in the folder ``staging``, on the same file system, so that
    nothing half-written ever shows in ``path``'s folder), with ``path``'s suffix; on success it replaces
    ``path`` in one rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    folder = path.parent if staging is None else Path(staging)
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix or ".tmp", dir=folder)
    os.close(fd)
    try:
        yield Path(tmp)
        _usual_permissions(tmp, 0o666)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


@contextmanager
def atomic_dir(path: str | Path, staging: str | Path | None = None) -> Iterator[Path]:
    """Yield an empty temporary folder beside ``path`` (or in ``staging``, as :func:`atomic_path`); on success it
    replaces the folder ``path`` (whatever it held before is removed)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    folder = path.parent if staging is None else Path(staging)
    folder.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=folder))
    try:
        yield tmp
        _usual_permissions(tmp, 0o777)
        shutil.rmtree(path, ignore_errors=True)
        os.replace(tmp, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def write_bytes(path: str | Path, data: bytes, staging: str | Path | None = None) -> None:
    """Write ``data`` atomically (see :func:`atomic_path`)."""
    with atomic_path(path, staging) as tmp:
        tmp.write_bytes(data)


def write_json(path: str | Path, data: object, indent: int = 2, staging: str | Path | None = None) -> None:
    """Write JSON atomically (UTF-8; paths and other non-JSON values as strings)."""
    write_bytes(path, (json.dumps(data, indent=indent, default=str) + "\n").encode("utf-8"), staging)


def safe_name(text: str) -> str:
    """``text`` as one file or folder name: characters other than letters, digits and ``-_.=`` become ``_``
    (e.g. a matcher spec ``aliked:projection=cube`` -> ``aliked_projection=cube``)."""
    return "".join(c if c.isalnum() or c in "-_.=" else "_" for c in text)
