"""The synthetic training-data engine: render scenes of :mod:`edm_sfm.data.scenes` into dataset folders.

One folder per scene (``scene_NNNN``)::

    images/pano_NNN.png   RGB, photometric augmentations baked in (exposure, white balance, noise, JPEG;
                          finish empty-home: :mod:`edm_sfm.data.capture`, with the capture's fixed nadir tripod)
    depth/pano_NNN.npy    float32 (H, W), metres along the ray, 0 where there is no surface (or the tripod)
    sparse/               COLMAP model: one EQUIRECTANGULAR camera, cam_from_world poses (pycolmap.Reconstruction)
    pairs.txt             "name_a name_b overlap" per line, every pair with overlap > 0 (min of both directions)
    scene.ply             the scene mesh (for dense-reconstruction evaluation)
    scene.json            settings, plan kind, seed; written last, so its presence marks a complete scene

A scene is rendered in a hidden ``.partial_scene_NNNN`` folder and renamed when complete: a re-run skips the
complete scenes and re-renders the rest (resumable).
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import asdict, dataclass
from itertools import combinations
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from edm_sfm.data import capture
from edm_sfm.data import correspondence as corr
from edm_sfm.data import layouts
from edm_sfm.data import pose_files
from edm_sfm.data import textures as tx
from edm_sfm.data.mesh import WORLD_FRAME
from edm_sfm.data.render import render_view
from edm_sfm.data.scenes import generate_scene
from edm_sfm.errors import InputError

FORMAT_VERSION = 3  # 2: ambient occlusion on a coarser grid, more suites and corridors; 3: walls never repeat


@dataclass(frozen=True)
class SynthConfig:
    """Settings of a generated dataset (stored in every ``scene.json``)."""

    views: int = 5
    width: int = 640
    height: int = 320
    seed: int = 0
    split: str = "train"
    supersample: int = 2
    light_scale: int = 2
    occlusion: float = 0.5
    photometric: bool = True
    tripod_probability: float = 0.3
    finish: str = "mixed"  # "mixed" | "textureless" | "empty-home" (see scenes.FINISHES)
    tripod: bool = True  # False: no tripod in any view (empty-home: the capture's tripod; others: the random disc)
    version: int = FORMAT_VERSION


def photometric(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Per-view camera effects on float RGB in [0, 1]: exposure (x0.7-1.4), white balance (+-6 % per channel),
    sensor noise (sigma 0-2 %, signal-dependent) and, half of the time, JPEG at quality 60-95. Returns uint8."""
    gain = np.exp(rng.uniform(np.log(0.7), np.log(1.4))) * rng.uniform(0.94, 1.06, 3)
    out = rgb * gain.astype(np.float32)
    sigma = rng.uniform(0.0, 0.02)
    out = out + rng.standard_normal(out.shape).astype(np.float32) * sigma * np.sqrt(np.clip(out, 0.02, 1.0))
    image = tx.to_uint8(np.clip(out, 0.0, 1.0))
    if rng.random() < 0.5:
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(60, 96))])
        image = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    return image


def scene_name(index: int) -> str:
    return f"scene_{index:04d}"


def view_names(views: int) -> list[str]:
    return [f"pano_{k:03d}.png" for k in range(views)]


def pair_overlaps(depths: dict[str, np.ndarray], poses: dict[str, tuple]) -> list[tuple[str, str, float]]:
    """(name_a, name_b, overlap) of every pair of views (overlap: :func:`edm_sfm.data.correspondence.overlap`)."""
    return [(a, b, corr.overlap(depths[a], depths[b], poses[a], poses[b])) for a, b in combinations(sorted(depths), 2)]


def write_pairs(path: Path, pairs: list[tuple[str, str, float]]) -> None:
    """``pairs.txt``: pairs with overlap > 0, one ``name_a name_b overlap`` per line."""
    lines = [f"{a} {b} {o:.4f}\n" for a, b, o in pairs if o > 0]
    path.write_text("".join(lines))


def read_pairs(path: Path) -> list[tuple[str, str, float]]:
    out = []
    for line in Path(path).read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            a, b, o = line.split()
            out.append((a, b, float(o)))
    return out


def render_scene(out_dir: Path, index: int, config: SynthConfig, threads: int | None = None) -> dict:
    """Generate scene ``index`` of ``config`` into ``out_dir/scene_NNNN`` (atomic). Returns its ``scene.json``."""
    final = out_dir / scene_name(index)
    work = out_dir / f".partial_{scene_name(index)}"
    shutil.rmtree(work, ignore_errors=True)
    (work / "images").mkdir(parents=True)
    (work / "depth").mkdir()
    started = time.perf_counter()
    gen = generate_scene(config.seed, index, config.split, finish=config.finish)
    rng = np.random.default_rng([tx.SPLIT_SEED[config.split], config.seed, index, 1])
    home = config.finish == "empty-home"
    if home:  # a tripod-mounted capture: 0.8-4.5 m steps, 1.45-1.6 m high, one camera rig for the tour
        poses_list = layouts.walk(gen, config.views, rng, (0.8, 4.5), (1.0, 2.5), (1.45, 1.6))
        rig = capture.make_rig(config.width, config.height,
                               np.random.default_rng([tx.SPLIT_SEED[config.split], config.seed, index, 2]),
                               with_tripod=config.tripod)
    else:
        poses_list = layouts.walk(gen, config.views, rng)
    names = view_names(config.views)
    depths, poses = {}, {}
    for name, (R, t) in zip(names, poses_list):
        tripod = 0.0
        if not home:
            tripod = float(rng.uniform(0.02, 0.07)) if rng.random() < config.tripod_probability else 0.0
            tripod = tripod if config.tripod else 0.0
        view = render_view(gen.scene, R, t, config.width, config.height, config.supersample,
                           occlusion=config.occlusion, tripod_radius=tripod, light_scale=config.light_scale,
                           threads=threads)
        if home:
            rgb = capture.apply(view["rgb"], rig, rng, augment=config.photometric)
            if rig.tripod_alpha is not None:  # the tripod moves with the camera: no scene depth there
                view["depth"] = np.where(rig.tripod_alpha > 0.01, np.float32(0.0), view["depth"])
        else:
            rgb = photometric(view["rgb"], rng) if config.photometric else tx.to_uint8(view["rgb"])
        cv2.imwrite(str(work / "images" / name), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        np.save(work / "depth" / (Path(name).stem + ".npy"), view["depth"])
        depths[name], poses[name] = view["depth"], (R, t)
    render_s = time.perf_counter() - started
    write_pairs(work / "pairs.txt", pair_overlaps(depths, poses))
    pose_files.write_gt_model(work / "sparse", names, poses_list, config.width, config.height)
    gen.scene.write_ply(work / "scene.ply")
    meta = {"config": asdict(config), "index": index, "kind": gen.plan.kind, "names": names,
            "rooms": len(set(gen.plan.room_of)), "doors": len(gen.plan.doors), "lights": len(gen.scene.lights),
            "triangles": int(len(gen.scene.mesh.triangles)), "world_frame": WORLD_FRAME,
            "render_seconds": round(render_s, 3), "seconds": round(time.perf_counter() - started, 3)}
    (work / "scene.json").write_text(json.dumps(meta, indent=1) + "\n")
    shutil.rmtree(final, ignore_errors=True)
    os.replace(work, final)
    return meta


def is_complete(scene_dir: Path, config: SynthConfig | None = None) -> bool:
    """Whether ``scene_dir`` holds a complete scene (made with ``config``, if given)."""
    meta = scene_dir / "scene.json"
    if not meta.exists():
        return False
    if config is None:
        return True
    stored = json.loads(meta.read_text()).get("config") or {}
    return {**asdict(SynthConfig()), **stored} == asdict(config)  # settings added later read as their defaults


def synthesize(out_dir: str | os.PathLike, scenes: int, config: SynthConfig, progress: bool = False,
               threads: int | None = None) -> Iterator[tuple[int, dict | None]]:
    """Generate ``scenes`` scenes into ``out_dir``, skipping complete ones; yields ``(index, meta or None if
    skipped)`` as it goes (so a caller can report progress)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    indices = range(scenes)
    if progress:
        from tqdm import tqdm

        indices = tqdm(indices, desc="scenes", unit="scene")
    for index in indices:
        if is_complete(out / scene_name(index), config):
            yield index, None
            continue
        yield index, render_scene(out, index, config, threads)


def scene_dirs(root: str | os.PathLike) -> list[Path]:
    """The scene folders of a dataset (folders holding ``pairs.txt``), or ``[root]`` if root is one itself."""
    root = Path(root)
    if (root / "pairs.txt").exists():
        return [root]
    return sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".") and (p / "pairs.txt").exists())


def dataset_scenes(root: str | os.PathLike, limit: int | None = None) -> list[Path]:
    """:func:`scene_dirs` of a folder given on the command line (the first ``limit``), or InputError."""
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"{root}: no such folder")
    scenes = scene_dirs(root)[:limit]
    if not scenes:
        raise InputError(f"{root}: no scenes of `edm-sfm data synth` in it")
    return scenes


