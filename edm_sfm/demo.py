"""``edm-sfm demo``: reconstruct the bundled synthetic sample and measure it against its ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pycolmap

from .colmap import registered_poses
from .data.sample import make_sample
from .evaluation import evaluate_poses
from .sfm.pipeline import ReconstructOptions, reconstruct


def estimated_poses(model_dir: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """name -> (R, t) cam_from_world of every registered image of a COLMAP model folder."""
    if not (model_dir / "images.bin").exists():
        return {}
    return registered_poses(pycolmap.Reconstruction(str(model_dir)))


def run_demo(out: str | Path, matcher: str = "sift", mapper: str = "gtsam", progress: bool = True) -> dict:
    """Render (once) and reconstruct the sample; returns the summary printed by the CLI."""
    out = Path(out)
    sample = out / "sample"
    truth = make_sample(sample)
    report = reconstruct(sample / "images", out / "reconstruction", ReconstructOptions(matcher=matcher, mapper=mapper),
                         progress=progress)
    estimated = estimated_poses(out / "reconstruction" / "sparse" / "0") if report["registered"] else {}
    metrics = evaluate_poses(estimated, truth["poses"])
    return {
        "images": report["images"],
        "registered": report["registered"],
        "median_position_error": metrics["median_position_error"],
        "max_position_error": metrics["max_position_error"],
        "median_rotation_error_deg": metrics["median_rotation_error_deg"],
        "scene_extent": truth["scene_extent"],
        "relative_position_error": metrics["median_position_error"] / truth["scene_extent"],
        "matcher": matcher,
        "mapper": mapper,
        "timings_s": report["timings_s"],
        "per_image": metrics["per_image"],
    }


def format_table(summary: dict) -> str:
    """A table of per-image errors and the summary figures."""
    lines = [f"{'image':<16} {'position error (m)':>19} {'rotation error (deg)':>21}"]
    for name, errors in sorted(summary["per_image"].items()):
        if errors is None:
            lines.append(f"{name:<16} {'not registered':>19}")
        else:
            lines.append(f"{name:<16} {errors['position_error']:>19.4f} {errors['rotation_error_deg']:>21.3f}")
    lines.append(
        f"registered {summary['registered']}/{summary['images']} | median position error "
        f"{summary['median_position_error']:.4f} m = {100 * summary['relative_position_error']:.2f} % of the "
        f"{summary['scene_extent']:.2f} m scene | median rotation error {summary['median_rotation_error_deg']:.3f} deg"
        f" | {summary['matcher']} + {summary['mapper']}, {sum(summary['timings_s'].values()):.1f} s"
    )
    return "\n".join(lines)
