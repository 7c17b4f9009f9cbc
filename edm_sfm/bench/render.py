"""Render-speed benchmark of the synthetic data engine: ``edm-sfm bench render``.

Renders views of generated scenes with the dataset settings (:class:`edm_sfm.data.generate.SynthConfig`:
2x adaptive supersampling, lighting on a 2x coarser grid, ambient occlusion, shadows) and prints frames/s
(scene building excluded and reported separately). The CPU time per frame (all threads) is printed too: on a
shared machine the wall-clock rate depends on the other load, CPU time much less.
"""

from __future__ import annotations

import os
import time

import numpy as np

from edm_sfm.data import layouts
from edm_sfm.data.generate import SynthConfig
from edm_sfm.data.render import render_view
from edm_sfm.data.scenes import generate_scene


def benchmark(width: int = 640, height: int = 320, frames: int = 20, scenes: int = 4, threads: int | None = None,
              config: SynthConfig = SynthConfig()) -> dict:
    """Render ``frames`` views spread over ``scenes`` generated scenes; returns timings."""
    built, render_s, cpu_s, count = 0.0, 0.0, 0.0, 0
    per_scene = max(1, frames // scenes)
    for index in range(scenes):
        started = time.perf_counter()
        gen = generate_scene(config.seed, index, config.split)
        poses = layouts.walk(gen, per_scene + 1, np.random.default_rng(index))
        render_view(gen.scene, *poses[0], 64, 32, 1, threads=threads)  # build the ray-casting structures
        built += time.perf_counter() - started
        started, cpu = time.perf_counter(), time.process_time()
        for R, t in poses[1:]:
            render_view(gen.scene, R, t, width, height, config.supersample, occlusion=config.occlusion,
                        light_scale=config.light_scale, threads=threads)
            count += 1
        render_s += time.perf_counter() - started
        cpu_s += time.process_time() - cpu
    return {"frames": count, "fps": count / render_s, "ms_per_frame": 1000 * render_s / count,
            "cpu_ms_per_frame": 1000 * cpu_s / count,
            "scene_build_s": built / scenes, "width": width, "height": height,
            "threads": threads or min(8, os.cpu_count() or 1), "load_average": os.getloadavg()[0]}
