"""Write a training checkpoint's model as a shipped-style safetensors file (to evaluate a run mid-way).

``edm-sfm export-weights RUN/checkpoints/last.pt OUT.safetensors``; torch loads only when a checkpoint is exported.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path


def export_checkpoint(checkpoint: str | Path, out: str | Path) -> int:
    """The model of ``checkpoint`` (``weights_only`` loading) -> ``out``; returns the checkpoint's step.

    The matching resolution is the run's training size, as :func:`edm_sfm.train.loop.train` stores it."""
    import torch

    from ..matching.edm.model import EDM, EdmConfig, save_weights

    state = torch.load(checkpoint, map_location="cpu", weights_only=True)
    config = EdmConfig.from_json(state["model_config"])
    size = state["config"].get("extra", {}).get("size")
    if size:
        config = replace(config, size=(int(size[0]), int(size[1])))
    model = EDM(config)
    model.load_state_dict(state["model"])
    step = int(state["step"])
    save_weights(model.eval(), out, {"steps": str(step), "train_config": json.dumps(state["config"])})
    return step
