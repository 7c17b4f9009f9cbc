"""Data: synthetic indoor 360° scenes with exact ground truth (the bundled sample)."""

from edm_sfm.data.synthetic import load_poses, make_sample, render_erp, sample_scene, sample_trajectory

__all__ = ["load_poses", "make_sample", "render_erp", "sample_scene", "sample_trajectory"]
