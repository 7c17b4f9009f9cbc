"""Seconds per pair of the EDM matcher: ``python -m edm_sfm.matching.edm.benchmark [--threads 2]``.

Times ``EdmMatcher.match`` (resize, network, sampling) on random 640x320 panoramas after a warm-up;
without ``--weights`` the network is randomly initialised (the same cost as trained weights).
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
                     threads: int | None = 2, repeats: int = 5, device: str = "cpu") -> dict:
    """Median and minimum seconds of one ``match`` call over ``repeats`` runs (after one warm-up)."""
    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(0)
    matcher = (EdmMatcher(weights, device=device, size=size) if weights
               else EdmMatcher(model=EDM(CONFIGS[config]), device=device, size=size))
    rng = np.random.default_rng(0)
    a, b = (rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8) for _ in range(2))
    matcher.match(a, b)
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        matcher.match(a, b)
        if matcher.device.type == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - started)
    return {"config": matcher.model.config.name, "parameters": count_parameters(matcher.model),
            "size": list(size), "threads": torch.get_num_threads(), "device": str(matcher.device),
            "median_s": statistics.median(times), "min_s": min(times)}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default="small", choices=sorted(CONFIGS))
    p.add_argument("--weights", default=None)
    p.add_argument("--size", type=int, nargs=2, default=(640, 320))
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--device", default="cpu")
    args = p.parse_args(argv)
    r = seconds_per_pair(args.config, args.weights, tuple(args.size), args.threads, args.repeats, args.device)
    print(f"EDM {r['config']} ({r['parameters'] / 1e6:.2f} M parameters), {r['size'][0]}x{r['size'][1]}, "
          f"{r['threads']} threads on {r['device']}: {r['median_s']:.3f} s per pair (median of {args.repeats}; "
          f"min {r['min_s']:.3f} s)")


if __name__ == "__main__":
    main()
