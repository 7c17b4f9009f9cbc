"""``edm-sfm bench dask``: pairs per second of ``reconstruct``'s matching (features,
every pair matched and verified, the database written) in one process and on local Dask clusters of single-threaded
workers (``--workers N``), for each matcher.

Each run starts from an empty output folder (so the features are extracted too), exhaustive pairs, no automatic
mask. The clusters are started and their matchers loaded before the clock starts. The serial run uses torch's and
OpenCV's default threads; a cluster's workers one thread each, so the ratio of 2 workers to 1 is the scaling.
Other jobs on the machine slow every column; the workers' CPU seconds do not depend on them, so each cluster's
``split`` (its workers' CPU seconds over its busiest worker's: N for work spread evenly over N workers) is the
speed-up that N free cores would give, driver overhead aside, and ``cores`` (its workers' CPU seconds over the
wall-clock seconds) how many cores they got.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from edm_sfm.images import ImageInfo, scan_folder
from edm_sfm.sfm.pipeline import ReconstructOptions, match_into_database


def sample_panoramas(folder: Path, count: int, width: int) -> Path:
    """The bundled sample's first ``count`` views rendered at ``width`` x ``width / 2`` into ``folder``."""
    from edm_sfm.data.sample import make_sample

    return Path(make_sample(folder, num_views=count, width=width, height=width // 2, gt_model=False)["out_dir"]) \
        / "images"


def matcher_options(matcher: str, device: str) -> dict:
    """The ``device`` for the matchers that run on torch."""
    return {} if matcher == "sift" else {"device": device}


def _pairs_per_second(infos: list[ImageInfo], out: Path, options: ReconstructOptions, client: object | None) -> dict:
    cpu = client.run(time.process_time) if client is not None else {}
    started = time.perf_counter()
    counts = match_into_database(infos, out / "database.db", options, progress=False, client=client)
    seconds = time.perf_counter() - started
    row = {"pairs": counts["matched"], "seconds": seconds, "pairs_per_s": counts["matched"] / seconds}
    if client is not None:
        used = [after - cpu[worker] for worker, after in client.run(time.process_time).items() if worker in cpu]
        row.update(worker_cpu_s=sum(used), split=sum(used) / max(max(used), 1e-9))
    return row


def benchmark(images: Path, matchers: list[str], workers: list[int], device: str = "cpu") -> list[dict]:
    """For each matcher: the serial run and one on a local cluster of each of ``workers``; rows of ``matcher``,
    ``workers`` (0: serial), ``pairs``, ``seconds``, ``pairs_per_s``, ``load_average`` (1 minute, after the run)
    and for a cluster ``worker_cpu_s`` (its workers' CPU seconds) and ``split`` (those over the busiest worker's)."""
    from edm_sfm.sfm.distributed import connect, warm_up

    infos = scan_folder(images)
    rows = []
    with tempfile.TemporaryDirectory(prefix="edm-sfm-bench-dask-") as scratch:
        def run(matcher: str, count: int, client: object | None) -> None:
            options = ReconstructOptions(matcher=matcher, auto_mask=False,
                                         matcher_options=matcher_options(matcher, device))
            result = _pairs_per_second(infos, Path(scratch) / f"{matcher}-{count}", options, client)
            rows.append({"matcher": matcher, "workers": count, **result, "load_average": os.getloadavg()[0]})

        for matcher in matchers:
            run(matcher, 0, None)
        for count in workers:
            with connect(None, count) as client:
                for matcher in matchers:
                    warm_up(client, matcher, matcher_options(matcher, device))
                    run(matcher, count, client)
    return rows


def format_table(rows: list[dict]) -> str:
    """One line per matcher: pairs/s serially and per cluster size, each size's speed-up over 1 worker and how
    evenly its workers shared the work (``split``)."""
    sizes = sorted({row["workers"] for row in rows if row["workers"]})
    head = ["matcher", "pairs", "serial"] + [f"{n} worker{'s' * (n > 1)}" for n in sizes]
    head += [f"{n}w/1w" for n in sizes if n > 1 and 1 in sizes] + [f"{n}w split" for n in sizes if n > 1]
    head += [f"{n}w cores" for n in sizes]
    lines = ["  ".join(f"{h:>10}" for h in head)]
    for matcher in dict.fromkeys(row["matcher"] for row in rows):
        rate = {row["workers"]: row["pairs_per_s"] for row in rows if row["matcher"] == matcher}
        split = {row["workers"]: row.get("split") for row in rows if row["matcher"] == matcher}
        cores = {row["workers"]: row.get("worker_cpu_s", 0.0) / row["seconds"] for row in rows
                 if row["matcher"] == matcher}
        pairs = next(row["pairs"] for row in rows if row["matcher"] == matcher)
        cells = [matcher, str(pairs)] + [f"{rate[n]:.2f}" for n in [0, *sizes]]
        cells += [f"{rate[n] / rate[1]:.2f}x" for n in sizes if n > 1 and 1 in sizes]
        cells += [f"{split[n]:.2f}" for n in sizes if n > 1] + [f"{cores[n]:.2f}" for n in sizes]
        lines.append("  ".join(f"{c:>10}" for c in cells))
    load = max(row["load_average"] for row in rows)
    lines.append(f"pairs/s of features + matching + verification + database; load average up to {load:.1f} on "
                 f"{os.cpu_count()} CPUs (other jobs slow every column); split: the workers' CPU seconds over the "
                 "busiest one's (N: the work spread evenly over N); cores: the workers' CPU seconds over the "
                 "wall-clock seconds (the cores they got)")
    return "\n".join(lines)
