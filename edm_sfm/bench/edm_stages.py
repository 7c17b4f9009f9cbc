"""Where EDM's matches go wrong: the angular error of every stride's prediction and how well the certainty
knows it, on pairs with dense ground truth (``edm-sfm bench edm-stages DATA``).

For each pair both directions are run (the network is symmetric) and each stride's bearings are compared
with the ground truth averaged into that stride's cells (the loss's own targets,
:func:`edm_sfm.train.loss.downsample_gt`). Per stride: the median error, the share of cells within one cell
(360° / cells across) and within 5°; and for the stride's certainty: how often the cells it trusts (> 0.5)
are right (error < 5° and a true match), how many of the right ones it trusts, and its AUROC as a detector of
right cells (on up to 20 000 cells sampled per pair). A low first-cell share at stride 16
means the coarse global matching fails; a good stride 16 with bad fine strides means the refiners do; good
errors with a poor AUROC means the network does not know where it is wrong.
"""

from __future__ import annotations

import math

import numpy as np

RIGHT_DEG = 5.0  # a cell is right when its match is a true one within this angle
SAMPLE_CELLS = 20000  # cells per pair and stride kept for the certainty statistics


def auroc(scores: np.ndarray, positive: np.ndarray) -> float:
    """Area under the ROC curve of ``scores`` as a detector of ``positive`` (ties count half); NaN if one
    class is empty."""
    pos, neg = int(positive.sum()), int((~positive).sum())
    if not pos or not neg:
        return math.nan
    order = np.argsort(scores, kind="mergesort")
    ranks = np.empty(len(scores), np.float64)
    ranks[order] = np.arange(1, len(scores) + 1)
    sorted_scores = scores[order]  # average the ranks of tied scores
    _, first, counts = np.unique(sorted_scores, return_index=True, return_counts=True)
    for start, count in zip(first[counts > 1], counts[counts > 1]):
        ranks[order[start:start + count]] = start + (count + 1) / 2.0
    return float((ranks[positive].sum() - pos * (pos + 1) / 2.0) / (pos * neg))


def stage_statistics(model, dataset, max_pairs: int | None = None, progress: bool = False) -> dict:
    """Per-stride errors and certainty quality of ``model`` (an :class:`EDM`) on ``dataset`` (items as
    :class:`edm_sfm.data.dataset.PairDataset`'s, no roll)."""
    import torch
    from tqdm import tqdm

    from ..matching.edm.model import normalise_images
    from ..sphere import angle_between
    from ..train.loss import downsample_gt

    count = len(dataset) if max_pairs is None else min(max_pairs, len(dataset))
    rng = np.random.default_rng(0)
    errors: dict[int, list[np.ndarray]] = {}
    certain: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
    model.eval()
    with torch.inference_mode():
        for index in tqdm(range(count), disable=not progress, unit="pair"):
            item = dataset[index]
            preds = model(normalise_images(item["image_a"][None]), normalise_images(item["image_b"][None]))
            flow = torch.stack([item["flow_a"], item["flow_b"]])
            truth = torch.stack([item["certainty_a"], item["certainty_b"]])
            width = item["image_a"].shape[-1]
            for stride, pred in preds.items():
                target, valid = downsample_gt(flow, truth, stride)
                angle = torch.rad2deg(angle_between(pred["bearing"].double().permute(0, 2, 3, 1),
                                                    target.double().permute(0, 2, 3, 1))).float().numpy()
                valid = valid[:, 0].numpy() > 0.5
                errors.setdefault(stride, []).append(angle[valid])
                right = (valid & (angle < RIGHT_DEG)).ravel()
                score = torch.sigmoid(pred["logit"][:, 0].float()).numpy().ravel()
                keep = rng.choice(len(score), min(SAMPLE_CELLS, len(score)), replace=False)
                certain.setdefault(stride, []).append((score[keep], right[keep]))
    out: dict = {"pairs": count, "width": int(width), "right_deg": RIGHT_DEG, "strides": {}}
    for stride in sorted(errors, reverse=True):
        err = np.concatenate(errors[stride]) if errors[stride] else np.zeros(0)
        cell_deg = 360.0 * stride / width
        score = np.concatenate([c[0] for c in certain[stride]])
        right = np.concatenate([c[1] for c in certain[stride]])
        trusted = score > 0.5
        out["strides"][stride] = {
            "cell_deg": round(cell_deg, 3),
            "median_deg": float(np.median(err)) if len(err) else math.nan,
            "within_cell": float((err < cell_deg).mean() * 100) if len(err) else math.nan,
            "within_5deg": float((err < RIGHT_DEG).mean() * 100) if len(err) else math.nan,
            "trusted_right": float(right[trusted].mean() * 100) if trusted.any() else math.nan,
            "right_trusted": float(trusted[right].mean() * 100) if right.any() else math.nan,
            "auroc": auroc(score, right),
        }
    return out


def format_table(result: dict) -> str:
    lines = [f"{result['pairs']} pairs at {result['width']} px wide; 'right' = a true match within "
             f"{result['right_deg']:g}°",
             f"{'stride':>6} {'cell°':>6} {'median°':>8} {'<1 cell%':>9} {'<5°%':>6} {'trusted right%':>15} "
             f"{'right trusted%':>15} {'AUROC':>6}"]
    for stride, s in result["strides"].items():
        lines.append(f"{stride:>6} {s['cell_deg']:>6.2f} {s['median_deg']:>8.2f} {s['within_cell']:>9.1f} "
                     f"{s['within_5deg']:>6.1f} {s['trusted_right']:>15.1f} {s['right_trusted']:>15.1f} "
                     f"{s['auroc']:>6.3f}")
    return "\n".join(lines)
