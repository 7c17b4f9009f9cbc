"""Azimuth-roll augmentation of a batch of pairs: an exact circular shift of columns with its GT and pose."""

from __future__ import annotations

import math

import torch

from ..sphere import wrap_difference

_PER_PIXEL_A = ("image_a", "flow_a", "certainty_a", "depth_a")
_PER_PIXEL_B = ("image_b", "flow_b", "certainty_b", "depth_b")


def _rot_y(angle: float) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _roll(x: torch.Tensor, shift: int, channels_first: bool) -> torch.Tensor:
    return torch.roll(x, shift, dims=-1 if channels_first else 1)


def roll_pair(item: dict, shift_a: int, shift_b: int) -> dict:
    """Roll image A by ``shift_a`` columns and B by ``shift_b`` (column c -> c + shift), with flows,
    certainties, depths and the pose ``cam_b_from_cam_a`` updated exactly. ``item`` holds one pair (no batch dim)."""
    out = dict(item)
    width = item["image_a"].shape[-1]
    for keys, shift, other in ((_PER_PIXEL_A, shift_a, "flow_b"), (_PER_PIXEL_B, shift_b, "flow_a")):
        if shift % width == 0:
            continue
        for key in keys:
            if key in out:
                out[key] = _roll(out[key], shift, key.startswith("image"))
        flow = out[other].clone()  # the other image's flow points into this one: its x moves
        flow[..., 0] = wrap_difference(flow[..., 0] + 2.0 * shift / width, 2.0)
        out[other] = flow
    if "rotation" in item:
        ra = _rot_y(2 * math.pi * shift_a / width).to(item["rotation"])
        rb = _rot_y(2 * math.pi * shift_b / width).to(item["rotation"])
        out["rotation"] = rb @ item["rotation"] @ ra.T
        out["translation"] = rb @ item["translation"]
    return out


def random_roll(item: dict, generator: torch.Generator) -> dict:
    """:func:`roll_pair` with independent uniform shifts in [0, W) drawn from ``generator``."""
    width = item["image_a"].shape[-1]
    shifts = torch.randint(0, width, (2,), generator=generator)
    return roll_pair(item, int(shifts[0]), int(shifts[1]))
