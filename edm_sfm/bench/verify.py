"""``edm-sfm bench verify``: how often two-view verification accepts pairs that do not overlap, and how often it
accepts pairs that do.

Sets (each pair matched once per matcher and cached under ``--work``; SIFT at 1024 wide, EDM as it matches):

- ``synth-apart`` (should fail): views of two data-engine scenes of *different* layouts (a scene rendered with
  another finish but the same seed and index has the same rooms and camera path, so it is left out);
- ``synth-overlap`` (should pass): views of one scene with a true overlap (``pairs.txt``) of at least 0.3;
- with ``--shared DIR`` holding ``data/`` (research and CC0 images, evaluation only): ``replica-apart``, the six
  Replica rooms against each other; ``polyhaven-apart``, the CC0 indoor panoramas against each other (pairs within
  one studio family left out: they may show the same room); ``outdoor-apart``, the outdoor pairs across scenes;
  ``outdoor``, the outdoor pairs themselves; ``rotation``, each polyhaven panorama against a rotated copy with
  another exposure (should pass as a pure rotation or a pose).

Scenes: ``--tours DIR [DIR ...]`` (``data synth`` datasets, e.g. 1024x512 walk-throughs), else four small scenes
rendered into ``--work`` (so the benchmark runs without the shared folder). The table gives, per matcher and set,
the pairs accepted, the rate, and what the solver's own tests accepted before this verifier ("solver only").
"""

from __future__ import annotations

import functools
import hashlib
import itertools
import json
import math
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..fileio import atomic_path
from ..geometry.verify import VerifyOptions, failure_kind
from ..matching.base import Matches
from .two_view import pose_error_deg

SIFT_WIDTH = 1024
SHOULD_FAIL = ("synth-apart", "replica-apart", "polyhaven-apart", "outdoor-apart")
SHOULD_PASS = ("synth-overlap", "outdoor", "rotation")
_FAMILIES = ("brown_photostudio", "christmas_photo_studio", "studio_small")  # may show one room twice
_OUTDOOR = {"sphorb_pairs/1_1.jpg": "sphorb1", "sphorb_pairs/1_2.jpg": "sphorb1", "sphorb_pairs/2_1.jpg": "sphorb2",
            "sphorb_pairs/2_2.jpg": "sphorb2", "stella_vslam_pair/equirectangular_image_001.jpg": "stella",
            "stella_vslam_pair/equirectangular_image_002.jpg": "stella"}


@dataclass(frozen=True)
class Pair:
    """Two images (paths) of a set; ``rotate`` > 0: B is A rotated (seeded by this number) with another exposure."""

    set: str
    a: Path
    b: Path
    rotate: int = 0

    @property
    def key(self) -> str:
        """A readable file name, unique through a hash of both paths."""
        digest = hashlib.blake2b(f"{self.a.resolve()}|{self.b.resolve()}|{self.rotate}".encode(), digest_size=4)
        return f"{self.a.stem}__{self.b.stem}__{digest.hexdigest()}"


def _scene_images(scene: Path) -> list[Path]:
    return sorted((scene / "images").glob("*.png")) + sorted((scene / "images").glob("*.jpg"))


def _layout(scene: Path) -> tuple:
    """What fixes a scene's rooms and camera path: (seed, split, index) of its ``scene.json``. Datasets rendered
    with another ``--finish`` but the same seed hold the same rooms, so such scenes are not "apart"."""
    try:
        meta = json.loads((scene / "scene.json").read_text())
        return meta["config"]["seed"], meta["config"]["split"], meta["index"]
    except (OSError, KeyError, ValueError):
        return (str(scene.resolve()),)


def synth_pairs(scenes: list[Path], per_scene: int, seed: int = 0) -> list[Pair]:
    """``per_scene`` overlapping pairs (overlap >= 0.3) of each scene and as many views of different scenes."""
    from ..data.generate import read_pairs

    rng = np.random.default_rng(seed)
    out: list[Pair] = []
    for scene in scenes:
        good = [(a, b) for a, b, o in read_pairs(scene / "pairs.txt") if o >= 0.3]
        for k in sorted(rng.permutation(len(good))[:per_scene]):
            out.append(Pair("synth-overlap", scene / "images" / good[k][0], scene / "images" / good[k][1]))
    images = [_scene_images(s) for s in scenes]
    layouts = [_layout(s) for s in scenes]
    combos = list(itertools.combinations(range(len(scenes)), 2))
    for n in range(per_scene * len(scenes) if combos else 0):
        i, j = combos[n % len(combos)]
        a, b = images[i][rng.integers(len(images[i]))], images[j][rng.integers(len(images[j]))]
        if layouts[i] != layouts[j]:  # drawn anyway, so the other pairs stay the same
            out.append(Pair("synth-apart", a, b))
    return out


def shared_pairs(data: Path) -> list[Pair]:
    """The pairs of the shared real / semi-real images that exist under ``data``."""
    out: list[Pair] = []
    replica = sorted((data / "replica360").glob("*-rgb.png"))
    out += [Pair("replica-apart", a, b) for a, b in itertools.combinations(replica, 2)]
    indoor = sorted((data / "polyhaven_indoor").glob("*.jpg"))
    family = {p: next((f for f in _FAMILIES if p.stem.startswith(f)), p.stem) for p in indoor}
    out += [Pair("polyhaven-apart", a, b) for a, b in itertools.combinations(indoor, 2) if family[a] != family[b]]
    outdoor = [data / k for k in _OUTDOOR if (data / k).is_file()]
    for a, b in itertools.combinations(outdoor, 2):
        same = _OUTDOOR[f"{a.parent.name}/{a.name}"] == _OUTDOOR[f"{b.parent.name}/{b.name}"]
        out.append(Pair("outdoor" if same else "outdoor-apart", a, b))
    out += [Pair("rotation", p, p, rotate=k + 1) for k, p in enumerate(indoor)]
    return out


def _read(pair: Pair, matcher: str) -> tuple[np.ndarray, np.ndarray]:
    from ..images import read_rgb
    from ..sphere import rotate_erp

    width = SIFT_WIDTH if matcher == "sift" else None
    rgb_a = read_rgb(pair.a, width)
    rgb_b = read_rgb(pair.b, width)
    if pair.rotate:
        rng = np.random.default_rng(pair.rotate)
        axis = rng.normal(size=3)
        axis *= rng.uniform(math.radians(20), math.radians(120)) / np.linalg.norm(axis)
        from ..geometry import rotation_from_axis_angle

        rotated = rotate_erp(rgb_b, rotation_from_axis_angle(axis)).astype(np.float64)
        gain, gamma = rng.uniform(0.6, 1.4), rng.uniform(0.8, 1.25)
        rgb_b = np.clip(255.0 * (np.clip(rotated * gain, 0, 255) / 255.0) ** gamma, 0, 255).astype(np.uint8)
    return rgb_a, rgb_b


@functools.lru_cache(maxsize=64)
def _scene_poses(scene: Path) -> dict:
    """The true poses of a scene, read once per scene."""
    from ..data.pose_files import load_poses

    return load_poses(scene)


def _true_pose(pair: Pair) -> tuple[np.ndarray, np.ndarray] | None:
    """cam_b_from_cam_a of a pair of one data-engine scene (its ``sparse/`` model), else None."""
    if pair.set != "synth-overlap":
        return None
    from .two_view import relative_gt

    poses = _scene_poses(pair.a.parent.parent)
    return relative_gt(poses[pair.a.name], poses[pair.b.name])


_MATCH_FIELDS = ("points_a", "points_b", "bearings_a", "bearings_b", "scores")


def cached_matches(pair: Pair, matcher_name: str, matcher, work: Path) -> tuple[Matches, int]:
    """A pair's matches and the matching width (matched once, then read from ``work``; a cache from before the
    points and groups were kept is matched again)."""
    path = work / "matches" / matcher_name / pair.set / f"{pair.key}.npz"
    if path.is_file():
        with np.load(path) as data:
            pooled = hasattr(matcher, "parts")  # a union's matches need their groups
            if all(k in data.files for k in _MATCH_FIELDS) and ("groups" in data.files or not pooled):
                groups = data["groups"] if "groups" in data.files else None
                return Matches(*(data[k] for k in _MATCH_FIELDS), groups), int(data["width"])
    rgb_a, rgb_b = _read(pair, matcher_name.partition(":")[0])
    m = matcher.match(rgb_a, rgb_b)
    item = {k: getattr(m, k) for k in _MATCH_FIELDS} | {"width": np.array(rgb_a.shape[1])}
    if m.groups is not None:
        item["groups"] = m.groups
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **item)
    return m, rgb_a.shape[1]


def cached_gravity(pair: Pair, matcher_name: str, work: Path) -> tuple[np.ndarray, np.ndarray]:
    """Both panoramas' gravity as the pipeline finds it (:func:`~edm_sfm.sfm.pair_work.gravity_vector`, NaN where
    there is none), at the matching size, computed once and then read from ``work``."""
    path = work / "gravity" / matcher_name / pair.set / f"{pair.key}.npz"
    if path.is_file():
        with np.load(path) as data:
            return data["a"], data["b"]
    from ..sfm.pair_work import gravity_vector

    rgb_a, rgb_b = _read(pair, matcher_name.partition(":")[0])
    a, b = gravity_vector(rgb_a), gravity_vector(rgb_b)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, a=a, b=b)
    return a, b


def render_default_scenes(work: Path) -> list[Path]:
    """Four small test-split scenes (6 views, 512x256), rendered once into ``work/scenes``."""
    from ..data.generate import SynthConfig, scene_dirs, synthesize

    root = work / "scenes"
    for _ in synthesize(root, 4, SynthConfig(views=6, width=512, height=256, split="test"), threads=1):
        pass
    return scene_dirs(root)


def run(pairs: list[Pair], matchers: list[str], work: Path, options: VerifyOptions, max_error_px: float = 2.0,
        progress: bool = False, cached_only: bool = False) -> list[dict]:
    """One row per (matcher, pair): accepted, reason and the verifier's statistics (``cached_only``: only the
    pairs whose matches are already in ``work``)."""
    from ..matching import load_matcher
    from ..matching.base import verify_pair
    from .two_view import parse_matcher_spec

    rows = []
    for name in matchers:  # a name or a spec with options (NAME:KEY=VALUE), the cache's folder
        base, spec_options = parse_matcher_spec(name)
        matcher = load_matcher(base, **spec_options)
        for pair in pairs:
            if cached_only and not (work / "matches" / name / pair.set / f"{pair.key}.npz").is_file():
                continue
            matches, width = cached_matches(pair, name, matcher, work)
            max_error_deg = max_error_px * 360.0 / float(width)
            gravity = cached_gravity(pair, name, work) if options.upright else None
            pose, verdict = verify_pair(matcher, matches, max_error_deg, options.min_inliers, options, gravity)
            row = {"matcher": name, "set": pair.set, "pair": pair.key, "accepted": verdict.accepted,
                   "status": verdict.status, "reason": verdict.reason, **verdict.stats}
            truth = _true_pose(pair)
            if truth is not None:
                row["pose_error_deg"] = pose_error_deg(pose.rotation, pose.translation, *truth) \
                    if pose.status != "failed" else 90.0
            rows.append(row)
            if progress:
                print(f"{name:5s} {pair.set:16s} {pair.key:70s} {verdict.status:14s} {verdict.reason}", flush=True)
    return rows


def _solver_accepts(row: dict) -> bool:
    """What verification accepted before this verifier: a pose from the solver with at least 15 inliers."""
    return row["solver"] != "failed" and row["inliers"] >= 15


def summarize(rows: list[dict]) -> dict:
    """Per matcher and set: pairs, accepted and ``solver_only`` (accepted by the solver's own tests); per matcher
    the false-accept and true-accept rates and the
    counts of the failure reasons (first word group before the number)."""
    out: dict = {}
    for matcher in dict.fromkeys(r["matcher"] for r in rows):
        mine = [r for r in rows if r["matcher"] == matcher]
        sets = {}
        for name in dict.fromkeys(r["set"] for r in mine):
            rows_of = [r for r in mine if r["set"] == name]
            sets[name] = {"pairs": len(rows_of), "accepted": sum(r["accepted"] for r in rows_of),
                          "solver_only": sum(_solver_accepts(r) for r in rows_of)}
        neg = [r for r in mine if r["set"] in SHOULD_FAIL]
        pos = [r for r in mine if r["set"] in SHOULD_PASS]
        out[matcher] = {"sets": sets,
                        "false_accept": sum(r["accepted"] for r in neg) / max(len(neg), 1), "negatives": len(neg),
                        "true_accept": sum(r["accepted"] for r in pos) / max(len(pos), 1), "positives": len(pos),
                        "reasons": dict(Counter("accepted" if r["accepted"] else failure_kind(r["reason"])
                                                for r in mine).most_common())}
        right = [r for r in mine if r["set"] == "synth-overlap" and r.get("pose_error_deg") is not None]
        out[matcher]["synth_overlap_right_pose"] = {  # pose within 10 degrees of the truth
            "pairs": len(right), "right": sum(r["pose_error_deg"] <= 10.0 for r in right),
            "right_accepted": sum(r["pose_error_deg"] <= 10.0 and r["accepted"] for r in right),
            "wrong_accepted": sum(r["pose_error_deg"] > 10.0 and r["accepted"] for r in right)}
    return out


def format_table(summary: dict) -> str:
    lines = [f"{'matcher':<8}{'set':<18}{'should':>8}{'pairs':>7}{'accepted':>10}{'rate':>8}{'solver only':>13}"]
    for matcher, s in summary.items():
        for name, c in s["sets"].items():
            should = "fail" if name in SHOULD_FAIL else "pass"
            lines.append(f"{matcher:<8}{name:<18}{should:>8}{c['pairs']:>7}{c['accepted']:>10}"
                         f"{100.0 * c['accepted'] / max(c['pairs'], 1):>7.1f}%{c['solver_only']:>13}")
        for label, count, rate in (("false accepts", s["negatives"], s["false_accept"]),
                                   ("true accepts", s["positives"], s["true_accept"])):
            lines.append(f"{matcher:<8}{label:<18}{'':>8}{count:>7}{'':>10}{100 * rate:>7.1f}%")
        r = s["synth_overlap_right_pose"]
        if r["pairs"]:
            lines.append(f"{matcher:<8}synth-overlap: pose within 10 deg {r['right']}/{r['pairs']}, of those accepted "
                         f"{r['right_accepted']}; wrong poses accepted {r['wrong_accepted']}")
    return "\n".join(lines)
