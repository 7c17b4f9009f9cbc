"""Write a training checkpoint's model as a shipped-style safetensors file (to evaluate a run mid-way).

    python -m edm_sfm.train.export RUN/checkpoints/last.pt OUT.safetensors
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import torch

from ..matching.edm.model import EDM, EdmConfig, save_weights


def export_checkpoint(checkpoint: str | Path, out: str | Path) -> int:
    """The model of ``checkpoint`` (``weights_only`` loading) -> ``out``; returns the checkpoint's step.

    The matching resolution is the run's training size, as :func:`edm_sfm.train.loop.train` stores it."""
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


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint", type=Path)
    p.add_argument("out", type=Path)
    args = p.parse_args()
    if not args.checkpoint.is_file():
        raise SystemExit(f"error: {args.checkpoint}: no such checkpoint")
    print(f"step {export_checkpoint(args.checkpoint, args.out)} -> {args.out}")


if __name__ == "__main__":
    main()
