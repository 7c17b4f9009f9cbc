"""Per-stride accuracy of an EDM model against ground truth: where in the coarse-to-fine chain the error goes.

    python recipes/edm_stride_errors.py DATASET [--weights W] [--pairs 24]

For random pairs of a dataset written by ``edm-sfm data synth`` (or ``data replica``), runs the network in eval
mode and prints, for every stride, the angular error of the predicted bearings at the GT-valid cells (median,
90th percentile, fraction above 5°), the same for cells with certainty > 0.8, their recall, and the paper's
regression loss (mean 1 − cos). A refiner that helps lowers the error from one stride to the next.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from edm_sfm.data.dataset import PairDataset
from edm_sfm.matching.edm.matcher import DEFAULT_WEIGHTS
from edm_sfm.matching.edm.model import load_model, normalise_images
from edm_sfm.train.loss import downsample_gt


def stride_errors(model, dataset: PairDataset, indices) -> dict[int, dict[str, float]]:
    acc: dict[int, dict[str, list]] = {}
    with torch.inference_mode():
        for i in indices:
            item = dataset[int(i)]
            a, b = (normalise_images(torch.as_tensor(item[k])[None]) for k in ("image_a", "image_b"))
            flow = torch.stack([torch.as_tensor(item["flow_a"]), torch.as_tensor(item["flow_b"])])
            certainty = torch.stack([torch.as_tensor(item["certainty_a"]), torch.as_tensor(item["certainty_b"])])
            for stride, pred in model(a, b).items():
                target, valid = downsample_gt(flow, certainty, stride)
                cos = (pred["bearing"].float() * target).sum(1)
                angle = torch.rad2deg(torch.acos(cos.clamp(-1, 1)))
                confident = torch.sigmoid(pred["logit"][:, 0]) > 0.8
                ok = valid[:, 0] > 0
                d = acc.setdefault(stride, {"all": [], "confident": [], "recall": [], "loss": []})
                d["all"].append(angle[ok].numpy())
                d["confident"].append(angle[ok & confident].numpy())
                d["recall"].append(float((ok & confident).sum() / max(1, ok.sum())))
                d["loss"].append(float(((1 - cos) * ok).sum() / ok.sum().clamp(min=1)))
    out = {}
    for stride, d in sorted(acc.items(), reverse=True):
        every, sure = np.concatenate(d["all"]), np.concatenate(d["confident"])
        out[stride] = {"median_deg": float(np.median(every)), "p90_deg": float(np.percentile(every, 90)),
                       "over_5deg": float(np.mean(every > 5)),
                       "confident_median_deg": float(np.median(sure)) if len(sure) else float("nan"),
                       "recall": float(np.mean(d["recall"])), "loss": float(np.mean(d["loss"]))}
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("dataset")
    p.add_argument("--weights", default=None, help="EDM safetensors (default: the shipped weights)")
    p.add_argument("--pairs", type=int, default=24)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None)
    args = p.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    model = load_model(args.weights or DEFAULT_WEIGHTS)
    width, height = model.config.size
    dataset = PairDataset(args.dataset, size=(width, height), roll_augment=False)
    indices = np.random.default_rng(args.seed).choice(len(dataset), min(args.pairs, len(dataset)), replace=False)
    print(f"{len(indices)} pairs at {width}x{height} (one pixel = {360 / width:.2f}°)")
    for stride, r in stride_errors(model, dataset, indices).items():
        print(f"stride {stride:2d}: median {r['median_deg']:6.2f}°  p90 {r['p90_deg']:6.2f}°  >5° {r['over_5deg']:.2f}  "
              f"certain>0.8: median {r['confident_median_deg']:6.2f}° recall {r['recall']:.2f}  loss {r['loss']:.4f}")


if __name__ == "__main__":
    main()
