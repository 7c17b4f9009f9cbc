"""``edm-sfm bench scale``: the time and peak memory of each stage of ``reconstruct`` as a capture grows.

For each N of ``--sizes``, the first N panoramas (in name order: the data engine's walk order, so a smaller N is a
shorter walk through the same home) of one scene written by ``edm-sfm data synth`` (or the bundled sample) are
reconstructed with ``--pairs retrieval --top-k K``, each in a fresh process from an empty output folder, and scored
against the scene's true poses (placed right: 10 cm and 2 degrees after the similarity alignment).

Stages: ``load_images``, ``mask_detection``, ``retrieval`` (every panorama's features and the ranking),
``matching`` (the selected pairs matched, verified and written), the gtsam mapper's own stages (``view_graph``,
``rotations``, ``translations``, ``tracks``, ``triangulation``, ``bundle_adjustment``, ``resection``, ...) and
``writing``. A thread in the child samples its resident memory (Linux ``/proc/self/statm``) every 20 ms; a stage's
peak is the highest sample inside its time span, less the resident memory before the run started (the imported
libraries). ``growth`` is the exponent b of ``seconds ~ pairs^b`` (least squares on the logarithms over the sizes
where the stage took at least 0.05 s): 1 is linear in the number of pairs, and a stage above 1.25 is flagged.
Other jobs on the machine slow every column; ``--threads 1`` keeps the numbers comparable between runs.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import resource
import shutil
import threading
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from edm_sfm.errors import InputError
from edm_sfm.fileio import write_json

FLAG_GROWTH = 1.25  # a stage whose time grows faster than pairs^1.25 is flagged
MIN_SECONDS = 0.05  # shorter stage times are too noisy to fit a growth to
_SAMPLE_S = 0.02


def _rss_bytes() -> int:
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


class _MemorySampler(threading.Thread):
    """Resident memory of this process every :data:`_SAMPLE_S` seconds, as ``(perf_counter, bytes)``."""

    def __init__(self):
        super().__init__(daemon=True)
        self.samples: list[tuple[float, int]] = []
        self._stop_event = threading.Event()

    def run(self) -> None:
        while not self._stop_event.is_set():
            self.samples.append((time.perf_counter(), _rss_bytes()))
            self._stop_event.wait(_SAMPLE_S)

    def stop(self) -> list[tuple[float, int]]:
        self._stop_event.set()
        self.join()
        return self.samples


def stage_spans(report: dict, start: float) -> list[tuple[str, float, float]]:
    """``(stage, begin, end)`` from a ``reconstruct`` report's durations, laid end to end from ``start``: the
    matching split into ``retrieval`` and ``matching``, the mapping into the mapper's own stages."""
    spans, t = [], start
    for name, seconds in report["timings_s"].items():
        if name == "matching" and "retrieval_seconds" in report["pairs"]:
            ranking = report["pairs"]["retrieval_seconds"]
            spans += [("retrieval", t, t + ranking), ("matching", t + ranking, t + seconds)]
        elif name == "mapping" and report["mapper"].get("timings_s"):
            u = t
            for stage, stage_s in report["mapper"]["timings_s"].items():
                spans.append((stage, u, u + stage_s))
                u += stage_s
        else:
            spans.append((name, t, t + seconds))
        t += seconds
    return spans


def stage_table(spans: list[tuple[str, float, float]], samples: list[tuple[float, int]], baseline: int) -> dict:
    """Per stage (repeated stages added up): ``seconds`` and ``peak_mb``, its highest memory sample above
    ``baseline`` (None when no sample fell inside it)."""
    times = np.array([t for t, _ in samples]) if samples else np.zeros(0)
    rss = np.array([b for _, b in samples]) if samples else np.zeros(0)
    out: dict[str, dict] = {}
    for stage, begin, end in spans:
        row = out.setdefault(stage, {"seconds": 0.0, "peak_mb": None})
        row["seconds"] = round(row["seconds"] + end - begin, 3)
        inside = rss[(times >= begin - _SAMPLE_S) & (times <= end + _SAMPLE_S)]
        if inside.size:
            peak = round(float(inside.max() - baseline) / 2**20, 1)
            row["peak_mb"] = peak if row["peak_mb"] is None else max(row["peak_mb"], peak)
    return out


def _child(images: str, out: str, options: dict, threads: int) -> None:
    """Runs in a fresh process: one reconstruction, its report and memory samples into ``out/scale_run.json``."""
    if threads:
        import cv2
        import torch

        torch.set_num_threads(threads)
        cv2.setNumThreads(threads)
    from edm_sfm.sfm.pipeline import ReconstructOptions, reconstruct

    baseline = _rss_bytes()
    sampler = _MemorySampler()
    sampler.start()
    start = time.perf_counter()
    try:
        report = reconstruct(images, out, ReconstructOptions(**options), progress=False)
    except InputError as error:  # one line for the parent to report (a traceback here would be lost work's noise)
        (Path(images).parent / "scale_error.txt").write_text(str(error))  # beside images/: out may not exist
        raise SystemExit(2) from None
    total = time.perf_counter() - start
    samples = sampler.stop()
    write_json(Path(out) / "scale_run.json", {
        "total_s": round(total, 3), "baseline_mb": round(baseline / 2**20, 1),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "stages": stage_table(stage_spans(report, start), samples, baseline)})


def _subset(scene: Path, names: list[str], folder: Path) -> Path:
    """``folder/images`` holding links to ``names`` in ``scene/images``."""
    images = folder / "images"
    images.mkdir(parents=True)
    for name in names:
        (images / name).symlink_to((scene / "images" / name).resolve())
    return images


def run_size(scene: Path, names: list[str], work: Path, options: dict, threads: int) -> dict:
    """Reconstruct ``names`` of ``scene`` in a fresh process from an empty ``work``; the row of one size."""
    import pycolmap

    from edm_sfm.bench.sfm import score
    from edm_sfm.data.pose_files import load_poses

    if work.exists():
        shutil.rmtree(work)
    images = _subset(scene, names, work)
    child = multiprocessing.get_context("spawn").Process(target=_child,
                                                         args=(str(images), str(work / "out"), options, threads))
    child.start()
    child.join()
    if child.exitcode != 0:
        error = work / "scale_error.txt"
        if error.is_file():
            raise InputError(f"reconstruct of {len(names)} panoramas: {error.read_text()}")
        raise RuntimeError(f"reconstruct of {len(names)} panoramas failed (exit code {child.exitcode}): see above")
    run = json.loads((work / "out" / "scale_run.json").read_text())
    report = json.loads((work / "out" / "report.json").read_text())
    model = work / "out" / "sparse" / "0"
    truth = load_poses(scene)
    placed = score(pycolmap.Reconstruction(str(model)) if model.is_dir() else None,
                   {name: truth[name] for name in names})
    return {"panoramas": len(names), "pairs": report["pairs"]["selected"], "verified": report["pairs"]["ok"],
            "registered": placed["registered"], "right": placed["accurate"], **run}


def growth(rows: list[dict], key: str = "seconds") -> dict[str, float | None]:
    """Per stage, the exponent b of ``key ~ pairs^b`` (least squares on logarithms) over the rows where the stage
    took at least :data:`MIN_SECONDS`; None with fewer than two such rows."""
    stages = dict.fromkeys(stage for row in rows for stage in row["stages"])
    out: dict[str, float | None] = {}
    for stage in stages:
        points = [(row["pairs"], row["stages"][stage][key]) for row in rows if stage in row["stages"]
                  and row["stages"][stage]["seconds"] >= MIN_SECONDS and (row["stages"][stage][key] or 0) > 0]
        if len({p for p, _ in points}) < 2:
            out[stage] = None
            continue
        x, y = np.log([p for p, _ in points]), np.log([v for _, v in points])
        out[stage] = round(float(np.polyfit(x, y, 1)[0]), 2)
    return out


def benchmark(scene: Path, sizes: list[int], work: Path, matcher: str = "sift", top_k: int = 10,
              max_size: int | None = None, threads: int = 0, progress: bool = True) -> dict:
    """One row per size (:func:`run_size`), the growth exponents of every stage's time and peak memory, and the
    options used."""
    from edm_sfm.sfm.pipeline import ReconstructOptions

    from edm_sfm.data.pose_files import load_poses
    from edm_sfm.images import scan_folder

    if not (scene / "images").is_dir():
        raise InputError(f"{scene}: not a scene written by `edm-sfm data synth` (no images/)")
    load_poses(scene)  # the truth is there (InputError if not) before any run starts
    names = [info.name for info in scan_folder(scene / "images")]  # reconstruct's panoramas, checked up front
    if max(sizes) > len(names) or min(sizes) < 2:
        raise InputError(f"--sizes {' '.join(map(str, sizes))}: {scene} has {len(names)} panoramas, "
                         "each size must be between 2 and that")
    options = asdict(ReconstructOptions(matcher=matcher, pairs="retrieval", top_k=top_k, max_size=max_size))
    rows = []
    for size in sorted(sizes):
        rows.append(run_size(scene, names[:size], work / f"n{size:04d}", options, threads))
        if progress:
            r = rows[-1]
            print(f"{size} panoramas: {r['pairs']} pairs, {r['right']}/{size} right, {r['total_s']:.1f} s, "
                  f"peak {r['peak_rss_mb']:.0f} MB", flush=True)
    return {"scene": str(scene), "matcher": matcher, "top_k": top_k, "max_size": max_size, "threads": threads,
            "rows": rows, "growth_seconds": growth(rows), "growth_peak_mb": growth(rows, "peak_mb"),
            "load_average": os.getloadavg()[0], "cpus": os.cpu_count()}


def format_table(result: dict) -> str:
    """Seconds (and peak MB above the baseline) per stage and size, with each stage's growth exponents."""
    rows = result["rows"]
    head = f"{'stage':<20}" + "".join(f"{str(r['panoramas']) + ' panos':>18}" for r in rows) + f"{'growth':>9}"
    head += f"{'mem growth':>12}{'share':>8}"
    counts = [f"{r['pairs']} ({r['right']})" for r in rows]
    lines = [head, f"{'pairs (right)':<20}" + "".join(f"{c:>18}" for c in counts)]
    for stage, b in result["growth_seconds"].items():
        cells = []
        for r in rows:
            s = r["stages"].get(stage)
            memory = "  -  " if s is None or s["peak_mb"] is None else f"{s['peak_mb']:.0f} MB"
            cells.append("-" if s is None else f"{s['seconds']:.2f} s {memory}")
        flag = " !" if b is not None and b > FLAG_GROWTH else ""
        mem = result["growth_peak_mb"].get(stage)
        last = rows[-1]["stages"].get(stage)
        share = f"{100 * last['seconds'] / rows[-1]['total_s']:.1f} %" if last is not None else "-"
        lines.append(f"{stage:<20}" + "".join(f"{c:>18}" for c in cells)
                     + f"{'-' if b is None else f'{b:.2f}':>9}{flag:<2}"
                     + f"{'-' if mem is None else f'{mem:.2f}':>10}{share:>8}")
    lines.append(f"{'total':<20}" + "".join(f"{r['total_s']:>16.1f} s" for r in rows))
    lines.append(f"{'peak resident':<20}" + "".join(f"{r['peak_rss_mb']:>15.0f} MB" for r in rows))
    lines.append(f"matcher {result['matcher']}, --pairs retrieval --top-k {result['top_k']}, threads "
                 f"{result['threads'] or 'default'}; growth: b of seconds ~ pairs^b (! above {FLAG_GROWTH}); "
                 "share: of the largest run's time; "
                 f"memory: peak resident above the libraries' baseline; load average {result['load_average']:.1f} "
                 f"on {result['cpus']} CPUs")
    return "\n".join(lines)
