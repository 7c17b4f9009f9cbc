"""Atomic file writes (a long job interrupted at any moment never leaves a half-written output) and safe
file names."""

from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path`` in one rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix or ".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; outputs get the usual permissions
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_json(path: str | Path, data: object) -> None:
    """Write JSON atomically (indented, UTF-8; paths and other non-JSON values as strings)."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, default=str) + "\n", encoding="utf-8")


def safe_name(text: str) -> str:
    """``text`` as one file or folder name: characters other than letters, digits and ``-_.=`` become ``_``
    (e.g. a matcher spec ``aliked:projection=cube`` -> ``aliked_projection=cube``)."""
    return "".join(c if c.isalnum() or c in "-_.=" else "_" for c in text)
