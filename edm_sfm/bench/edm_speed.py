"""Seconds per pair of the EDM matcher: ``edm-sfm bench edm-speed [--threads 2]``.

Times ``EdmMatcher.match`` (resize, network, photometric refinement unless ``--refine 0``, sampling) on
random 640x320 panoramas after a warm-up; ``--size`` is the resolution the network runs at;
without ``--weights`` the network is randomly initialised (the same cost as trained weights). ``--batch N``
(N > 1) times ``match_batch`` on N pairs instead (the warps only) and reports pairs per second, the figure
for a GPU: ``--device cuda --batch 8``.
"""

from __future__ import annotations

import statistics
import time

import numpy as np


def seconds_per_pair(config: str = "small", weights: str | None = None, size: tuple[int, int] = (640, 320),
                     threads: int | None = 2, repeats: int = 5, device: str = "cpu", batch: int = 1,
                     refine: int = 4) -> dict:
    """Median and minimum seconds per pair over ``repeats`` runs (after one warm-up) of one ``match`` call, or
    with ``batch`` > 1 of one ``match_batch`` call on ``batch`` pairs (divided by ``batch``)."""
    import torch

    from ..matching.edm.matcher import EdmMatcher
    from ..matching.edm.model import CONFIGS, EDM, count_parameters

    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(0)
    matcher = (EdmMatcher(weights, device=device, size=size, refine=refine) if weights
               else EdmMatcher(model=EDM(CONFIGS[config]), device=device, size=size, refine=refine))
    rng = np.random.default_rng(0)
    a, b = (rng.integers(0, 255, (320, 640, 3), dtype=np.uint8) for _ in range(2))

    def run() -> None:
        if batch > 1:
            matcher.match_batch([(a, b)] * batch)
        else:
            matcher.match(a, b)

    run()
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        run()
        if matcher.device.type == "cuda":
            torch.cuda.synchronize()
        times.append((time.perf_counter() - started) / batch)
    return {"config": matcher.model.config.name, "parameters": count_parameters(matcher.model),
            "size": list(size), "threads": torch.get_num_threads(), "device": str(matcher.device),
            "batch": batch, "refine": refine, "median_s": statistics.median(times), "min_s": min(times),
            "pairs_per_s": 1.0 / statistics.median(times)}
