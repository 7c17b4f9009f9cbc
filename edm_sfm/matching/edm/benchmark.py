"""Seconds per pair of the EDM matcher: ``python -m edm_sfm.matching.edm.benchmark [--threads 2]``.

Times ``EdmMatcher.match`` (resize, network, photometric refinement unless ``--refine 0``, sampling) on
random 640x320 panoramas after a warm-up; ``--size`` is the resolution the network runs at;
without ``--weights`` the network is randomly initialised (the same cost as trained weights). ``--batch N``
(N > 1) times ``match_batch`` on N pairs instead (the warps only) and reports pairs per second, the figure
for a GPU: ``--device cuda --batch 8``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from .matcher import EdmMatcher
from .model import CONFIGS, EDM, count_parameters


def seconds_per_pair(config: str = "small", weights: str | None = None, size: tuple[int, int] = (640, 320),
                     threads: int | None = 2, repeats: int = 5, device: str = "cpu", batch: int = 1,
                     refine: int = 4) -> dict:
    """Median and minimum seconds per pair over ``repeats`` runs (after one warm-up) of one ``match`` call, or
    with ``batch`` > 1 of one ``match_batch`` call on ``batch`` pairs (divided by ``batch``)."""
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


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default="small", choices=sorted(CONFIGS))
    p.add_argument("--weights", default=None)
    p.add_argument("--size", type=int, nargs=2, default=(640, 320))
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--device", default="cpu")
    p.add_argument("--batch", type=int, default=1, help="pairs per forward pass (match_batch when > 1)")
    p.add_argument("--refine", type=int, default=4, help="photometric refinement radius, 0: off (default 4)")
    args = p.parse_args(argv)
    r = seconds_per_pair(args.config, args.weights, tuple(args.size), args.threads, args.repeats, args.device,
                         args.batch, args.refine)
    print(f"EDM {r['config']} ({r['parameters'] / 1e6:.2f} M parameters), network at {r['size'][0]}x{r['size'][1]}, "
          f"refine {r['refine']} px, "
          f"{r['threads']} threads on {r['device']}, batch {r['batch']}: {r['median_s']:.3f} s per pair, "
          f"{r['pairs_per_s']:.2f} pairs/s (median of {args.repeats}; min {r['min_s']:.3f} s)")


if __name__ == "__main__":
    main()
