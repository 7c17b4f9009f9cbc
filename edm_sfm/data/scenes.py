"""A random scene of the data engine: a plan of rooms (:mod:`edm_sfm.data.layouts`), finished as a furnished
interior (:mod:`edm_sfm.data.interiors`) or as an empty home (:mod:`edm_sfm.data.empty_home`)."""

from __future__ import annotations

import numpy as np

from edm_sfm.data import empty_home
from edm_sfm.data import textures as tx
from edm_sfm.data.interiors import furnished_scene
from edm_sfm.data.layouts import GeneratedScene, free_mask, make_plan
from edm_sfm.data.mesh import SceneBuilder

# textureless: plain paint walls and ceilings, painted or carpeted floors; empty-home: see edm_sfm.data.empty_home
FINISHES = ("mixed", "textureless", "empty-home")


def generate_scene(seed: int, index: int = 0, split: str = "train", kind: str | None = None,
                   finish: str = "mixed") -> GeneratedScene:
    """A random indoor scene, deterministic from ``(seed, index, split, finish)``; texture sources and procedural
    seed streams come from the split's :class:`~edm_sfm.data.textures.TexturePool`. ``finish`` "mixed" and
    "textureless" furnish it (:func:`~edm_sfm.data.interiors.furnished_scene`); "empty-home" makes an unfurnished
    home of 3-5 rooms (``kind`` default "home")."""
    if finish not in FINISHES:
        raise ValueError(f"unknown finish {finish!r} (choose from {', '.join(FINISHES)})")
    pool = tx.TexturePool(split)
    rng = np.random.default_rng([pool.seed_tag, seed, index])
    if finish == "empty-home":
        plan = make_plan(rng, kind or "home")
        b = SceneBuilder()
        blocked = empty_home.build(b, plan, pool, rng)
        scene, clearance = b.build(ambient=float(rng.uniform(0.4, 0.55))), 0.4
    else:
        plan = make_plan(rng, kind)
        (scene, blocked), clearance = furnished_scene(plan, pool, rng, finish), 0.35
    return GeneratedScene(scene, plan, free_mask(plan, blocked, clearance), (pool.seed_tag, seed, index))
