"""Matching on a Dask cluster: ``reconstruct --dask tcp://HOST:8786`` or ``--workers N`` (a local cluster).

The features of each panorama (for matchers with per-image features) and then each pair's matching and
two-view verification run as Dask tasks on the workers; each worker process loads its matcher once
(:func:`_matcher`). The results come back to ``reconstruct``'s process, which alone writes ``OUT`` (the feature
cache and the database) in the order a serial run writes them, so the database is the same as a serial run's
(bit for bit where the matcher is deterministic: the keypoint indices depend on the order of the pairs; EDM's
matches depend on torch's thread count, one on a worker). Consecutive pairs go out in tasks of as many as take
about :data:`TASK_SECONDS` (Dask's own cost, some milliseconds of the scheduler's CPU a task, shares the cores
with the workers on a small cluster), at most :meth:`ClusterMatching.window` tasks at a time; a pair is written as
soon as it and every pair before it are back, so an interrupted run keeps all but those few, and a re-run sends only
the pairs not in the database.

Workers read the panoramas themselves, by the absolute path that ``reconstruct`` sees: the images folder (and
``--weights``) must be at the same path on every worker (a shared file system); ``OUT`` need not be. The pairs'
inputs (masked features, masks) are tasks of their own, so a worker that dies loses nothing: Dask runs its tasks
again on another worker.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import sys
import threading
import time
import warnings
from collections import Counter, OrderedDict
from collections.abc import Callable, Hashable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from tqdm import tqdm

from ..errors import InputError
from ..images import ImageInfo, read_rgb
from ..matching import load_matcher
from ..matching.base import Features, Matcher
from .pair_work import PairResult, extract_features, match_features, match_pair, verify

if TYPE_CHECKING:
    from distributed import Client, Future

log = logging.getLogger(__name__)

CONNECT_TIMEOUT_S = 5.0  # an unreachable scheduler address fails after this long
MIN_WINDOW = 8  # tasks out at a time: at least this many, and 4 per worker thread
# a task holds as many consecutive pairs as take about this long (the running mean of the pairs' seconds on the
# workers; one pair until the first is back), at most MAX_BATCH: a SIFT pair at 512 wide (0.07 s) then shares
# Dask's cost of one task with 4 others
TASK_SECONDS = 0.3
MAX_BATCH = 16
_MATCHERS_KEPT = 2  # matchers a worker keeps loaded (a long-lived cluster serving runs of other settings)
_IMAGES_KEPT = 8  # panoramas a worker keeps decoded (EDM's pairs revisit images)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters (malloc.h)
# a local cluster's workers without Dask's statistical profiler (a stack sample of every thread each 10 ms, for the
# dashboard) or GIL monitor: with them 45 SIFT pairs at 2048 wide took 49-53 worker CPU seconds against 44-46 s in
# two of three paired runs, the same in the third (2026-12-18); remote workers are started so as the README shows
LOCAL_CLUSTER_CONFIG = {"distributed.worker.profile.enabled": False,
                        "distributed.admin.system-monitor.gil.enabled": False}


def require_dask() -> None:
    """InputError (one line) unless Dask's ``distributed`` can be imported."""
    try:
        import distributed  # noqa: F401
    except ImportError as error:
        raise InputError(f"--dask / --workers need Dask ({error}): pip install 'edm-sfm[dask]'") from None


@contextmanager
def connect(address: str | None, workers: int | None) -> Iterator[Client]:
    """``with connect(address, workers) as client:`` a client of the scheduler at ``address``, or of a local cluster
    of ``workers`` single-threaded worker processes (closed on exit)."""
    require_dask()
    from distributed import Client, LocalCluster

    quiet = logging.DEBUG if log.isEnabledFor(logging.DEBUG) else logging.WARNING
    logging.getLogger("distributed").setLevel(quiet)  # its INFO lines (every connection) only with -v
    if address is None:
        import dask

        with dask.config.set(LOCAL_CLUSTER_CONFIG):  # the nannies hand it to every worker they start
            local = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                                 silence_logs=quiet)
        with local, Client(local) as client:
            yield client
        return
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError, TypeError) as error:
        reason = " ".join(str(error).split()) or type(error).__name__
        raise InputError(f"--dask {address}: cannot reach a Dask scheduler there ({reason})") from None
    with client:
        if not client.nthreads():
            log.warning("the Dask scheduler at %s has no workers yet: the work waits for them", address)
        yield client


@dataclass(frozen=True)
class MatcherSpec:
    """What a worker needs to load a matcher and verify as ``reconstruct`` does (small: sent with every task)."""

    name: str
    options: tuple[tuple[str, Any], ...]
    max_error_px: float
    min_inliers: int

    @classmethod
    def of(cls, name: str, matcher_options: dict, max_error_px: float = 2.0, min_inliers: int = 15) -> MatcherSpec:
        return cls(name, tuple(sorted(matcher_options.items())), max_error_px, min_inliers)


class FeatureStore(Protocol):
    """What :class:`edm_sfm.sfm.pipeline.FeatureStore` offers the cluster (a protocol: that module imports this
    one)."""

    cache: Any  # its images' reader: ``max_width`` is the matching width

    def source(self, info: ImageInfo) -> str: ...

    def pending(self, infos: list[ImageInfo]) -> list[ImageInfo]: ...

    def add(self, info: ImageInfo, features: Features, source: str | None = None) -> None: ...

    def get(self, info: ImageInfo) -> Features: ...


# --- on the workers ---------------------------------------------------------------------------------------------

_LOCK = threading.Lock()
_MATCHERS: OrderedDict[str, Matcher] = OrderedDict()
_IMAGES: OrderedDict[tuple, np.ndarray] = OrderedDict()


def _matcher(spec: MatcherSpec) -> Matcher:
    """This worker process's matcher of ``spec``, loaded on its first task; its tasks use one CPU thread each."""
    key = repr((spec.name, spec.options))
    with _LOCK:
        if key not in _MATCHERS:
            _MATCHERS[key] = load_matcher(spec.name, **dict(spec.options))
            _one_thread()
            while len(_MATCHERS) > _MATCHERS_KEPT:
                _MATCHERS.popitem(last=False)
        _MATCHERS.move_to_end(key)
        return _MATCHERS[key]


def _one_thread() -> None:
    """Each task on one CPU thread (OpenCV, and torch where the matcher uses it): the parallelism is across tasks,
    one worker thread per core. And glibc's malloc as in a plain process: Dask's nanny starts its workers with
    ``MALLOC_TRIM_THRESHOLD_=65536``, which also pins the mmap threshold at 128 KiB, so that every large array is
    mapped and unmapped anew (EDM 3x slower per pair, measured); glibc's own ceilings are set back instead."""
    import cv2

    cv2.setNumThreads(1)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)
    if sys.platform.startswith("linux") and "MALLOC_TRIM_THRESHOLD_" in os.environ:
        try:
            libc = ctypes.CDLL("libc.so.6")
        except OSError:  # not glibc
            return
        libc.mallopt(_M_MMAP_THRESHOLD, 32 << 20)  # glibc's dynamic threshold's ceiling on 64-bit
        libc.mallopt(_M_TRIM_THRESHOLD, 64 << 20)  # twice it, as glibc's dynamic rule keeps it


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return "a worker"


def _read(path: str, max_width: int | None) -> np.ndarray:
    """A panorama at matching width, as ``reconstruct`` reads it; InputError where this worker cannot see it."""
    try:
        stat = os.stat(path)
    except OSError as error:
        raise InputError(f"{path}: not readable on the Dask worker {_worker_name()} ({error.strerror}); the images "
                         "folder must be at the same path on every worker (a shared file system)") from None
    key = (path, stat.st_size, stat.st_mtime_ns, max_width)
    with _LOCK:
        if key in _IMAGES:
            _IMAGES.move_to_end(key)
            return _IMAGES[key]
    rgb = read_rgb(path, max_width)
    with _LOCK:
        _IMAGES[key] = rgb
        while len(_IMAGES) > _IMAGES_KEPT:
            _IMAGES.popitem(last=False)
    return rgb


def _value(data: Any) -> Any:
    """A task that returns its argument: data held by the scheduler, so it is recomputed where a worker is lost
    (scattered data would be lost with it)."""
    return data


def _unpack(mask: tuple[np.ndarray, tuple[int, int]] | None) -> np.ndarray | None:
    if mask is None:
        return None
    bits, (height, width) = mask
    return np.unpackbits(bits, count=height * width).reshape(height, width).astype(bool)


def extract_task(spec: MatcherSpec, path: str, max_width: int | None) -> Features:
    """The unmasked features of one panorama."""
    return extract_features(_matcher(spec), _read(path, max_width))


def features_pairs_task(spec: MatcherSpec, features: dict[int, Features], widths: dict[int, int],
                        pairs: list[tuple[int, int]]) -> tuple[list[PairResult], float]:
    """Pairs matched from their panoramas' masked features (by index) and verified; with the seconds they took."""
    started = time.perf_counter()
    matcher, results = _matcher(spec), []
    for i, j in pairs:
        matches = match_features(matcher, features[i], features[j], widths[i], widths[j])
        results.append(verify(matcher, matches, features[i].size[0], spec.max_error_px, spec.min_inliers,
                              (features[i].gravity, features[j].gravity)))
    return results, time.perf_counter() - started


def images_pairs_task(spec: MatcherSpec, infos: dict[int, ImageInfo], max_width: int | None,
                      masks: dict[int, tuple | None], pairs: list[tuple[int, int]]) -> tuple[list[PairResult], float]:
    """Pairs matched from their panoramas (a matcher without per-image features: EDM), masked and verified; with
    the seconds they took."""
    started = time.perf_counter()
    matcher, results = _matcher(spec), []
    for i, j in pairs:
        rgb_a, rgb_b = _read(str(infos[i].path), max_width), _read(str(infos[j].path), max_width)
        unpacked = {infos[k].name: _unpack(masks[k]) for k in (i, j) if masks[k] is not None}
        matches = match_pair(matcher, rgb_a, rgb_b, infos[i], infos[j], unpacked)
        results.append(verify(matcher, matches, rgb_a.shape[1], spec.max_error_px, spec.min_inliers))
    return results, time.perf_counter() - started


def warm_up(client: Client, name: str, matcher_options: dict) -> None:
    """Load the matcher on every worker now (a benchmark's timing then leaves the loading out)."""
    spec = MatcherSpec.of(name, matcher_options)
    client.run(lambda: _matcher(spec).name)


# --- in reconstruct's process -----------------------------------------------------------------------------------


def _result(future: Future, what: str) -> Any:
    """A task's result; a task whose workers kept dying (out of memory?) as one line."""
    from distributed import KilledWorker

    try:
        return future.result()
    except KilledWorker:
        raise InputError(f"{what}: every Dask worker that ran it died (out of memory? see the workers' logs); the "
                         "pairs done are in the database, re-run to resume") from None


class _Shared:
    """Data futures of the pairs' inputs (:func:`_value`), each made once and dropped after its last pair has been
    submitted (its dependent tasks keep it on the cluster as long as they need it)."""

    def __init__(self, client: Client, uses: Counter):
        self.client, self.uses = client, uses
        self._futures: dict[Hashable, Future] = {}

    def get(self, key: Hashable, make: Callable[[], Any]) -> Future:
        if key not in self._futures:
            with warnings.catch_warnings():  # a panorama's features or mask: a few MB in the task, on purpose
                warnings.filterwarnings("ignore", message="Sending large graph")
                self._futures[key] = self.client.submit(_value, make(), pure=False)
        future = self._futures[key]
        self.uses[key] -= 1
        if not self.uses[key]:
            del self._futures[key]
        return future


def _mask_key(mask: np.ndarray) -> tuple[str, tuple[int, ...]]:
    """A mask's identity: equal masks (one camera-fixed mask for a whole capture) go to the cluster once."""
    packed = np.packbits(mask)
    return hashlib.blake2b(packed.tobytes(), digest_size=16).hexdigest(), mask.shape


class ClusterMatching:
    """``match_into_database``'s work on a Dask cluster: features into a
    :class:`~edm_sfm.sfm.pipeline.FeatureStore`, then the pairs' results in order."""

    def __init__(self, client: Client, spec: MatcherSpec, max_size: int | None, progress: bool = True):
        self.client, self.spec, self.max_size, self.progress = client, spec, max_size, progress
        self._window, self._window_at = MIN_WINDOW, 0.0

    def window(self) -> int:
        """Tasks out at a time: 4 per worker thread (so that every worker stays busy while the one pair that
        the next write waits for finishes), at least :data:`MIN_WINDOW`; asked of the scheduler once a second."""
        if time.monotonic() - self._window_at > 1.0:
            self._window = max(MIN_WINDOW, 4 * sum(self.client.nthreads().values()))
            self._window_at = time.monotonic()
        return self._window

    @staticmethod
    def batch(seconds_per_pair: float | None) -> int:
        """Pairs in the next task: as many as take about :data:`TASK_SECONDS`, 1 to :data:`MAX_BATCH`."""
        if seconds_per_pair is None:
            return 1
        return int(min(MAX_BATCH, max(1, round(TASK_SECONDS / max(seconds_per_pair, 1e-6)))))

    def extract(self, store: FeatureStore, infos: list[ImageInfo], spec: MatcherSpec | None = None) -> None:
        """The features of those of ``infos`` that ``store`` has neither in memory nor on disk, extracted on the
        workers by ``spec``'s matcher (default: the pairs') and handed to ``store`` (which writes them to disk)."""
        from distributed import as_completed

        spec = spec or self.spec
        todo = store.pending(infos)
        futures = {self.client.submit(extract_task, spec, str(Path(info.path).resolve()), store.cache.max_width,
                                      pure=False): (info, store.source(info)) for info in todo}
        for future in tqdm(as_completed(futures), total=len(futures), desc=f"features ({spec.name}, dask)",
                           unit="image", disable=not self.progress or not futures):
            info, source = futures.pop(future)
            store.add(info, _result(future, f"the features of {info.name}"), source)

    def pairs(self, todo: list[tuple[int, int]], infos: list[ImageInfo], store: FeatureStore | None,
              masks: dict[str, np.ndarray]) -> Iterator[tuple[tuple[int, int], PairResult]]:
        """Each pair of ``todo`` matched and verified on the workers, yielded in the order of ``todo`` (with
        ``store``: from its masked features, else from the panoramas and their ``masks``)."""
        from distributed import as_completed

        spec = self.spec
        if store is not None:
            shared = _Shared(self.client, Counter(k for pair in todo for k in pair))
        else:
            keys = {info.name: _mask_key(masks[info.name]) for info in infos if info.name in masks}
            shared = _Shared(self.client, Counter(keys[infos[k].name] for pair in todo for k in pair
                                                  if infos[k].name in keys))
            located = [replace(info, path=Path(info.path).resolve()) for info in infos]

        def submit(batch: list[tuple[int, int]]) -> Future:
            ends = [k for pair in batch for k in pair]
            if store is not None:
                features = {k: shared.get(k, lambda k=k: store.get(infos[k])) for k in ends}
                return self.client.submit(features_pairs_task, spec, features, {k: infos[k].width for k in ends},
                                          batch, pure=False)
            packed = {k: shared.get(keys[infos[k].name], lambda k=k: (np.packbits(masks[infos[k].name]),
                                                                      masks[infos[k].name].shape))
                      if infos[k].name in keys else None for k in ends}
            return self.client.submit(images_pairs_task, spec, {k: located[k] for k in ends}, self.max_size,
                                      packed, batch, pure=False)

        out = as_completed()
        index: dict[Future, tuple[int, int]] = {}  # a task's first pair (in todo) and its number of pairs
        back: dict[int, PairResult] = {}
        sent, seconds_per_pair = 0, None
        for n, (i, j) in enumerate(todo):
            while sent < len(todo) and len(index) < self.window():
                count = min(self.batch(seconds_per_pair), len(todo) - sent)
                future = submit(todo[sent:sent + count])
                index[future] = (sent, count)
                out.add(future)
                sent += count
            while n not in back:
                future = next(out)
                first, count = index.pop(future)
                a, b = todo[first]
                more = f" and the {count - 1} after it" if count > 1 else ""
                results, seconds = _result(future, f"the pair {infos[a].name} - {infos[b].name}{more}")
                mean = seconds / count
                seconds_per_pair = mean if seconds_per_pair is None else 0.7 * seconds_per_pair + 0.3 * mean
                back.update(zip(range(first, first + count), results))
            yield (i, j), back.pop(n)
