"""Data: synthetic indoor 360° scenes with exact ground truth, dense GT correspondences, datasets and readers.

* :mod:`~edm_sfm.data.mesh`, :mod:`~edm_sfm.data.render`, :mod:`~edm_sfm.data.sample` - meshes and scenes, the
  ray-cast ERP renderer, the bundled sample; :mod:`~edm_sfm.data.pose_files` - true poses as files;
* :mod:`~edm_sfm.data.scenes` - generated scenes: :mod:`~edm_sfm.data.layouts` (procedural floor plans,
  walk-through trajectories), :mod:`~edm_sfm.data.interiors` (surfaces, furniture, lights),
  :mod:`~edm_sfm.data.empty_home` (the empty-home finish);
* :mod:`~edm_sfm.data.generate` - dataset folders (images, depth, sparse, pairs.txt, scene.ply);
* :mod:`~edm_sfm.data.correspondence` - ``gt_warp`` and ``overlap`` from depth and poses;
* :mod:`~edm_sfm.data.dataset` - ``PairDataset`` (torch) with the azimuth-roll augmentation;
* :mod:`~edm_sfm.data.readers` - Stanford2D3D, Matterport3D (prepared ERP), Replica 360.

The ``edm-sfm data`` commands are in :mod:`edm_sfm.cli.data`.
"""

from edm_sfm.data.pose_files import load_poses
from edm_sfm.data.render import render_erp, render_view
from edm_sfm.data.sample import make_sample, sample_scene, sample_trajectory

__all__ = ["load_poses", "make_sample", "render_erp", "render_view", "sample_scene", "sample_trajectory"]
