"""The data engine's rooms: no wall shows another wall's patch of texture (a patch repeated on every wall gave
rendered pairs a second, turned pose that fitted as well as the true one)."""

from __future__ import annotations

import numpy as np
import pytest

from edm_sfm.data.scenes import generate_scene


def _overlap(a0: float, a1: float, b0: float, b1: float, period: float, eps: float = 1e-6) -> bool:
    """Whether [a0, a1] and [b0, b1] (each shorter than ``period``) overlap on a circle of that length."""
    return (b0 - a0) % period < a1 - a0 - eps or (a0 - b0) % period < b1 - b0 - eps


def wall_patches(scene) -> list[tuple[int, tuple, tuple[float, float, float, float]]]:
    """(material, plane, (u0, u1, v0, v1) texture box in metres) of every wall triangle."""
    mesh = scene.mesh
    walls = {i for i, m in enumerate(scene.materials) if m.name.startswith("wall_")}
    out = []
    for t in np.nonzero(np.isin(mesh.material_ids, list(walls)))[0]:
        corners = mesh.vertices[mesh.triangles[t]]
        normal = np.cross(corners[1] - corners[0], corners[2] - corners[0])
        normal = np.round(normal / np.linalg.norm(normal), 6)
        plane = (*(float(x) for x in normal), round(float(normal @ corners[0]), 6))
        uv = mesh.uvs[t]
        out.append((int(mesh.material_ids[t]), plane, (*np.sort(uv[:, 0])[[0, 2]], *np.sort(uv[:, 1])[[0, 2]])))
    return out


@pytest.mark.parametrize("finish,seed", [("mixed", 3), ("mixed", 8), ("textureless", 5), ("empty-home", 2)])
def test_no_two_walls_show_the_same_patch(finish: str, seed: int) -> None:
    scene = generate_scene(seed, split="test", finish=finish).scene
    patches = wall_patches(scene)
    assert len({plane for _, plane, _ in patches}) >= 4  # a room's four walls at least
    for i, (mat_a, plane_a, box_a) in enumerate(patches):
        size_u, size_v = scene.materials[mat_a].size_m
        for mat_b, plane_b, box_b in patches[i + 1:]:
            if mat_b != mat_a or plane_b == plane_a:
                continue
            same = (_overlap(box_a[0], box_a[1], box_b[0], box_b[1], size_u)
                    and _overlap(box_a[2], box_a[3], box_b[2], box_b[3], size_v))
            assert not same, f"walls {plane_a} and {plane_b} show the same patch of {scene.materials[mat_a].name}"
