"""The training loop: AdamW with the paper's two learning rates, deterministic data order and augmentation
(functions of seed and step, so a resumed run continues identically), checkpoints, CSV/JSON logs."""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Iterable, Sequence

import torch
from torch.utils.data import DataLoader, Dataset

from ..errors import InputError
from ..matching.edm.model import CONFIGS, EDM, normalise_images, save_weights
from ..sphere import angle_between, grid_to_bearing
from .augment import random_roll
from .config import TrainConfig, lr_factor
from .loss import edm_loss

_TENSOR_KEYS = ("image_a", "image_b", "flow_a", "flow_b", "certainty_a", "certainty_b")


def collate(items: Sequence[dict]) -> dict[str, torch.Tensor]:
    """Stack the tensors the loss needs (names and other fields are dropped)."""
    return {k: torch.stack([torch.as_tensor(it[k]) for it in items]) for k in _TENSOR_KEYS}


def build_model(config: TrainConfig) -> EDM:
    torch.manual_seed(config.seed)
    model = EDM(CONFIGS[config.model])
    if config.init == "xfeat":
        from ..matching.edm.encoder import load_xfeat_backbone

        load_xfeat_backbone(model.encoder, config.xfeat_weights)
    elif config.init != "scratch":
        _load_init(model, Path(config.init))
    try:
        frozen_modules(model, config)  # a stride the network lacks stops here, before anything is written
    except ValueError as error:
        raise InputError(f"--train-strides: {error}") from error
    return model.to(config.device)


def _load_init(model: EDM, path: Path) -> None:
    """Start from the weights of an EDM safetensors file of the same configuration."""
    from ..matching.edm.model import load_model

    if not path.is_file():
        raise InputError(f"--init {path}: not 'scratch', 'xfeat' or an existing .safetensors file")
    source = load_model(path)
    if source.config.name != model.config.name:
        raise InputError(f"--init {path} holds a {source.config.name!r} model, not {model.config.name!r}")
    model.load_state_dict(source.state_dict())


def frozen_modules(model: EDM, config: TrainConfig) -> list[torch.nn.Module]:
    """The modules ``config.train_strides`` leaves untrained: the encoder and the other strides' heads."""
    if config.train_strides is None:
        return []
    trained = {id(m) for s in config.train_strides for m in model.stride_modules(s)}
    strides = model.config.coarse_strides + model.config.fine_strides
    return [model.encoder] + [m for s in strides for m in model.stride_modules(s) if id(m) not in trained]


def build_optimizer(model: EDM, config: TrainConfig) -> torch.optim.AdamW:
    """AdamW over the trained parameters: the encoder at ``lr_encoder``, the heads at ``lr``; frozen
    modules (``train_strides``) get ``requires_grad=False`` and no optimizer state."""
    for module in frozen_modules(model, config):
        module.requires_grad_(False)
    groups = [{"params": [p for p in params if p.requires_grad], "lr": lr}
              for params, lr in ((model.encoder_parameters(), config.lr_encoder),
                                 (model.head_parameters(), config.lr))]
    return torch.optim.AdamW(groups, weight_decay=config.weight_decay)


def _set_train_mode(model: EDM, config: TrainConfig) -> None:
    """Train mode, except the frozen modules (their BatchNorm statistics stay as loaded)."""
    model.train()
    for module in frozen_modules(model, config):
        module.eval()


def _batches(n: int, batch_size: int, seed: int, start_step: int, steps: int) -> Iterable[list[int]]:
    """Index batches of steps [start_step, steps): epoch e is a permutation seeded by (seed, e)."""
    per_epoch = max(1, n // batch_size)
    for step in range(start_step, steps):
        epoch, k = divmod(step, per_epoch)
        order = torch.randperm(n, generator=torch.Generator().manual_seed(seed * 100003 + epoch))
        yield order[k * batch_size:(k + 1) * batch_size].tolist() if n >= batch_size else order.tolist()


class _Augmented(Dataset):
    """Roll-augments item i of step s with a generator seeded by (seed, s, position in the batch)."""

    def __init__(self, dataset: Dataset, seed: int, enabled: bool) -> None:
        self.dataset, self.seed, self.enabled = dataset, seed, enabled

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key: tuple[int, int, int]) -> dict:
        index, step, slot = key
        item = self.dataset[index]
        if not self.enabled:
            return item
        return random_roll(item, torch.Generator().manual_seed((self.seed * 1000003 + step) * 64 + slot))


def save_checkpoint(path: Path, model: EDM, optimizer: torch.optim.Optimizer, step: int, config: TrainConfig) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save({"model": model.state_dict(), "optimizer": optimizer.state_dict(), "step": step,
                "config": asdict(config), "model_config": model.config.to_json(),
                "torch_rng": torch.get_rng_state()}, tmp)
    tmp.replace(path)


def _snapshot(model: EDM, path: Path, step: int, config: TrainConfig) -> None:
    """The weights at ``step`` as a matcher's safetensors file (to choose the shipped step on validation later);
    the model goes back to its training mode."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    save_weights(model, tmp, {"steps": str(step), "train_config": json.dumps(asdict(config))})
    tmp.replace(path)


def load_checkpoint(path: Path, model: EDM, optimizer: torch.optim.Optimizer) -> int:
    """Restore model, optimizer and RNG from a checkpoint (``weights_only=True``); returns its step."""
    state = torch.load(path, map_location="cpu", weights_only=True)
    model.load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    torch.set_rng_state(state["torch_rng"])
    return int(state["step"])


class _Log:
    """CSV or JSON-lines log; a resumed run keeps the rows up to its checkpoint's step (later rows were
    written by the interrupted run after its last checkpoint and are about to be redone)."""

    def __init__(self, path: Path, fmt: str, resume_step: int) -> None:
        self.path, self.fmt = path, fmt
        self.fields: list[str] | None = None
        if path.exists() and not resume_step:
            path.unlink()
        elif path.exists():
            lines = path.read_text().splitlines(keepends=True)
            step = (lambda line: json.loads(line)["step"]) if fmt == "json" else (lambda line: int(line.split(",")[0]))
            head = [] if fmt == "json" else lines[:1]
            path.write_text("".join(head + [line for line in lines[len(head):] if step(line) <= resume_step]))

    def write(self, row: dict) -> None:
        if self.fmt == "json":
            with self.path.open("a") as f:
                f.write(json.dumps(row) + "\n")
            return
        new = not self.path.exists()
        self.fields = self.fields or list(row)
        with self.path.open("a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.fields, extrasaction="ignore")
            if new:
                writer.writeheader()
            writer.writerow(row)


def _autocast(config: TrainConfig):
    if config.amp == "none" or not config.device.startswith("cuda"):
        return torch.autocast("cpu", enabled=False)
    return torch.autocast("cuda", dtype=torch.bfloat16 if config.amp == "bf16" else torch.float16)


def train(config: TrainConfig, dataset: Dataset, resume: bool = False, progress: bool = True) -> dict:
    """Train on ``dataset`` (items as ``edm_sfm.data.dataset.PairDataset``'s) and write, under ``config.out``:
    ``checkpoints/last.pt`` (every ``checkpoint_every`` steps and at the end), ``log.csv`` or ``log.jsonl``,
    ``model.safetensors``. ``resume`` continues from ``checkpoints/last.pt`` when it exists."""
    from tqdm import tqdm

    out = Path(config.out)
    model = build_model(config)  # first: a bad --init stops before anything is written
    out.mkdir(parents=True, exist_ok=True)
    optimizer = build_optimizer(model, config)
    scaler = torch.amp.GradScaler("cuda", enabled=config.amp == "fp16" and config.device.startswith("cuda"))
    ckpt = out / "checkpoints" / "last.pt"
    start = load_checkpoint(ckpt, model, optimizer) if resume and ckpt.exists() else 0
    log = _Log(out / ("log.jsonl" if config.log_format == "json" else "log.csv"), config.log_format, start)
    data = _Augmented(dataset, config.seed, config.roll_augment)
    sampler = [[(i, step, slot) for slot, i in enumerate(batch)]
               for step, batch in zip(range(start, config.steps),
                                      _batches(len(dataset), config.batch_size, config.seed, start, config.steps))]
    loader = DataLoader(data, batch_sampler=sampler, collate_fn=collate, num_workers=config.workers)
    if len(dataset):  # the matcher's default resolution is the training one (in the snapshots too)
        height, width = dataset[0]["image_a"].shape[-2:]
        model.config = replace(model.config, size=(int(width), int(height)))
    _set_train_mode(model, config)
    min_stride = min(config.train_strides) if config.train_strides else config.min_stride
    bar = tqdm(total=config.steps, initial=start, disable=not progress, unit="step", dynamic_ncols=True)
    started, pairs, loss_value, step = time.perf_counter(), 0, float("nan"), start
    for step, batch in enumerate(loader, start=start + 1):
        batch = {k: v.to(config.device) for k, v in batch.items()}
        with _autocast(config):
            preds = model(normalise_images(batch["image_a"]), normalise_images(batch["image_b"]), min_stride)
        if config.train_strides:
            preds = {s: p for s, p in preds.items() if s in config.train_strides}
        flow = torch.cat([batch["flow_a"], batch["flow_b"]])
        certainty = torch.cat([batch["certainty_a"], batch["certainty_b"]])
        loss, parts = edm_loss(preds, flow, certainty, config.lam, config.regression)
        for group, base in zip(optimizer.param_groups, (config.lr_encoder, config.lr)):
            group["lr"] = base * lr_factor(step, config)
        optimizer.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.unscale_(optimizer)
        torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        scaler.step(optimizer)
        scaler.update()
        loss_value = float(loss.detach())
        pairs += len(batch["image_a"])
        rate = pairs / (time.perf_counter() - started)
        bar.update(1)
        bar.set_postfix(loss=f"{loss_value:.4f}", pairs_s=f"{rate:.2f}")
        if step % config.log_every == 0 or step == config.steps:
            log.write({"step": step, "loss": loss_value, **parts, "pairs_per_s": rate,
                       "elapsed_s": time.perf_counter() - started})
        out_of_time = config.time_limit_s is not None and time.perf_counter() - started > config.time_limit_s
        if step % config.checkpoint_every == 0 or step == config.steps or out_of_time:
            save_checkpoint(ckpt, model, optimizer, step, config)
        if config.snapshot_every and step % config.snapshot_every == 0:
            _snapshot(model, out / "snapshots" / f"step_{step:06d}.safetensors", step, config)
        if out_of_time:
            break
    bar.close()
    done = step if start < config.steps else start
    save_weights(model.eval(), out / "model.safetensors",
                 {"steps": str(done), "train_config": json.dumps(asdict(config))})
    return {"steps": done, "start_step": start, "final_loss": loss_value, "out": str(out),
            "seconds": time.perf_counter() - started}


@torch.inference_mode()
def evaluate(model: EDM, batches: Iterable[dict[str, torch.Tensor]], device: str = "cpu") -> dict[str, float]:
    """Angular error (degrees) of the final A→B matches at GT-valid pixels: median, mean, % under 1° and 5°."""
    model.eval()
    errors = []
    for batch in batches:
        warp, _ = model.match(normalise_images(batch["image_a"].to(device)),
                              normalise_images(batch["image_b"].to(device)))
        width = batch["image_a"].shape[-1]
        pred = grid_to_bearing(warp[..., :width, 2:].double())
        gt = grid_to_bearing(torch.nan_to_num(batch["flow_a"].to(device).double()))
        valid = batch["certainty_a"].to(device) > 0.5
        errors.append(torch.rad2deg(angle_between(pred[valid], gt[valid])).float().cpu())
    err = torch.cat(errors) if errors else torch.zeros(0)
    if not len(err):
        return {"median_deg": math.nan, "mean_deg": math.nan, "under_1deg": math.nan, "under_5deg": math.nan}
    return {"median_deg": float(err.median()), "mean_deg": float(err.mean()),
            "under_1deg": float((err < 1).float().mean() * 100), "under_5deg": float((err < 5).float().mean() * 100)}
