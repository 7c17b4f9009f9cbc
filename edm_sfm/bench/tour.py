"""``edm-sfm bench tour``: the whole pipeline (matcher -> database -> mapper) on rendered walk-throughs.

``bench sfm`` gives every mapper the same synthetic keypoints; this benchmark starts from *images*: scenes written
by ``edm-sfm data synth`` (e.g. ``--views-per-scene 12 --finish textureless``: plain painted rooms joined by
doorways, the case where SIFT finds little), matched by each matcher exactly as ``reconstruct`` does (same pair
selection, two-view verification and keypoint quantisation), then mapped by each mapper on that one database,
and scored against the scene's true poses after a Sim(3) alignment. Databases are kept in ``--work`` per scene
and matcher, so a re-run (or another ``--mappers`` list) re-uses the matching.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from edm_sfm.bench.sfm import MAPPERS, run_one, score
from edm_sfm.bench.two_view import parse_matcher_spec
from edm_sfm.data.pose_files import load_poses
from edm_sfm.errors import InputError
from edm_sfm.fileio import safe_name
from edm_sfm.images import scan_folder
from edm_sfm.sfm.pipeline import ReconstructOptions, match_into_database

MATCHERS = ("sift", "edm")


def bench_tour(scene: Path, work: Path, matchers=MATCHERS, mappers=MAPPERS, progress: bool = False,
               pairs: str = "exhaustive", max_error_px: float = ReconstructOptions.max_error_px) -> dict:
    """Match one scene with each matcher (a name or a ``NAME:KEY=VALUE,...`` spec) and run each mapper on each
    database; one row per matcher. ``max_error_px``: the two-view inlier threshold, as ``reconstruct``'s."""
    if not (scene / "images").is_dir() or not (scene / "sparse").is_dir():
        raise InputError(f"{scene}: not a scene written by `edm-sfm data synth` (needs images/ and sparse/)")
    truth = load_poses(scene)
    infos = scan_folder(scene / "images")
    rows = []
    for matcher in matchers:
        name, options = parse_matcher_spec(matcher)
        folder = safe_name(matcher)
        if max_error_px != ReconstructOptions.max_error_px:
            folder += f"_err{max_error_px:g}px"
        out = work / scene.name / folder
        out.mkdir(parents=True, exist_ok=True)
        start = time.perf_counter()
        settings = ReconstructOptions(matcher=name, pairs=pairs, matcher_options=options, max_error_px=max_error_px)
        counts = match_into_database(infos, out / "database.db", settings, progress)
        row = {"scene": scene.name, "matcher": matcher, "pairs": counts,
               "matching_s": round(time.perf_counter() - start, 2), "mappers": {}}
        for mapper in mappers:
            rec, timings = run_one(mapper, out / "database.db", out)
            row["mappers"][mapper] = {**score(rec, truth), "seconds": timings}
        rows.append(row)
    return {"scene": scene.name, "images": len(infos), "rows": rows}


def summarize(scenes: list[dict]) -> dict:
    """Per matcher and mapper: registered, accurate (within 10 cm and 2° after a robust alignment) and images
    summed over the scenes; the median over scenes of the median position error of all registered images (metres;
    a scene with fewer than 3 registered counts as infinitely wrong); scenes won (most accurate images, then the
    lowest median error)."""
    out: dict = {}
    rows = [row for s in scenes for row in s["rows"]]
    for matcher in dict.fromkeys(r["matcher"] for r in rows):
        mine = [r for r in rows if r["matcher"] == matcher]
        mappers = list(mine[0]["mappers"])

        def error(r: dict, m: str) -> float:
            e = r["mappers"][m]["median_position_error_m"]
            return e if r["mappers"][m]["registered"] >= 3 and np.isfinite(e) else np.inf

        wins = {m: 0 for m in mappers}
        for r in mine:
            wins[min(mappers, key=lambda m: (-r["mappers"][m]["accurate"], error(r, m)))] += 1
        out[matcher] = {m: {key: int(sum(r["mappers"][m][key] for r in mine))
                            for key in ("registered", "accurate", "images")}
                        | {"median_position_error_m": float(np.median([error(r, m) for r in mine])),
                           "scenes_won": wins[m],
                           "seconds": round(sum(r["mappers"][m]["seconds"]["total"] for r in mine), 2)}
                        for m in mappers}
    return out


def format_table(scenes: list[dict]) -> str:
    lines = [f"{'scene':<12}{'matcher':<8}{'ok pairs':>9}  {'mapper':<20}{'reg':>7}{'acc':>5}{'rot°':>9}{'pos m':>9}"
             f"{'sec':>8}"]
    for s in scenes:
        for row in s["rows"]:
            ok = f"{row['pairs']['ok']}/{row['pairs']['selected']}"
            for mapper, r in row["mappers"].items():
                lines.append(f"{s['scene']:<12}{row['matcher']:<8}{ok:>9}  {mapper:<20}"
                             f"{r['registered']:>3}/{r['images']:<3}"
                             f"{r['accurate']:>5}{r['median_rotation_error_deg']:>9.3f}{r['median_position_error_m']:>9.4f}"
                             f"{r['seconds']['total']:>8.2f}")
    return "\n".join(lines)
