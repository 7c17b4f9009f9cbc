"""The torch device a network runs on, from the ``--device`` option."""

from __future__ import annotations

import torch

from ..errors import InputError


def resolve_device(device: str | None) -> torch.device:
    """``"auto"`` (or None): cuda when there is one, else the CPU; otherwise the named device, checked."""
    if device in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        resolved = torch.device(device)
    except (RuntimeError, TypeError) as error:
        raise InputError(f"--device {device!r}: not a torch device (e.g. auto, cpu, cuda, cuda:1)") from error
    if resolved.type == "cuda" and not torch.cuda.is_available():
        raise InputError(f"--device {device}: this machine has no CUDA GPU (use cpu or auto)")
    return resolved
