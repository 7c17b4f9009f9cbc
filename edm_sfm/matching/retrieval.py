"""Which panoramas look alike: the ranking behind ``reconstruct --pairs retrieval`` (and ``--loops``) and the
candidates ``localize`` matches a query with.

Both rank by local descriptors aggregated per panorama, so nothing is trained or downloaded: SIFT and ALIKED
descriptors are local, and a turn of the camera about the vertical only shifts an ERP image sideways, so neither
ranking changes with it (beyond the few features at the seam).

* **votes** (:func:`vote_counts`): mutual nearest neighbours among the ``RANK_FEATURES`` strongest descriptors of
  two panoramas (no ratio test), ``localize``'s ranking of map panoramas for a query; one small matching per pair,
  so all pairs of N panoramas cost N²/2 of them.
* **VLAD** (:class:`Vlad`, the default of :func:`similarity`): a vocabulary of ``VLAD_CLUSTERS`` centres by
  k-means on a sample of the capture's own descriptors, each panorama's descriptors' residuals summed per centre,
  normalised (per centre, signed square root, overall), compared by cosine similarity: one matrix product for all
  pairs.
* **vlad+votes**: each panorama's VLAD shortlist re-ranked by votes.

On a 200-panorama empty-home walk-through at 512x256 (README, "Pairs by retrieval") VLAD chose the truest pairs
and was the fastest: of its K = 10 pairs per panorama 94 % (SIFT) / 98 % (ALIKED) overlap by 0.3 or more,
against 87 % for vlad+votes and 70 % for votes (SIFT), in 3.5 s against 8 s and 35 s. Votes favour panoramas
rich in features, which become everyone's neighbours.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from .base import Features
from .sift import mutual_ratio_matches

RANK_FEATURES = 512  # descriptors per panorama for the votes
VLAD_FEATURES = 2048  # descriptors per panorama for VLAD
VLAD_CLUSTERS = 64
METHODS = ("votes", "vlad", "vlad+votes")


def rank_descriptors(features: Features, count: int = RANK_FEATURES) -> np.ndarray:
    """The ``count`` strongest descriptors of a panorama (of a union's features, the first extractor's: one
    descriptor space), strongest first."""
    features = features.group(0)
    return features.descriptors[np.argsort(-features.scores, kind="stable")[:count]]


def vote_count(desc_a: np.ndarray, desc_b: np.ndarray) -> int:
    """Mutual nearest neighbours between two descriptor sets (unit norm), no ratio test."""
    return len(mutual_ratio_matches(desc_a, desc_b, 1.0)[0])


def vote_counts(query: np.ndarray, others: list[np.ndarray], batch: int = 32) -> np.ndarray:
    """:func:`vote_count` of ``query`` with each of ``others``, ``batch`` of them in one matrix product (the same
    counts: a row's best must be its only best, as ``d1 < d2`` is there, and rows sharing a best count once)."""
    votes = np.zeros(len(others), np.int64)
    query = np.ascontiguousarray(query, np.float32)
    if len(query) < 1:
        return votes
    for start in range(0, len(others), batch):
        group = [np.asarray(o, np.float32) for o in others[start:start + batch]]
        width = max(len(o) for o in group)
        if width < 2:
            continue
        stacked = np.zeros((len(group), width, query.shape[1]), np.float32)
        for k, other in enumerate(group):
            stacked[k, :len(other)] = other
        sim = (query @ stacked.reshape(-1, query.shape[1]).T).reshape(len(query), len(group), width)
        for k, other in enumerate(group):
            sim[:, k, len(other):] = -np.inf
        best = sim.argmax(axis=2)  # (rows, group)
        best_sim = np.take_along_axis(sim, best[..., None], axis=2)[..., 0]
        only = (sim == best_sim[..., None]).sum(axis=2) == 1
        column_best = sim.max(axis=0)  # (group, width)
        keep = only & (best_sim >= column_best[np.arange(len(group))[None], best])
        marked = np.zeros((len(group), width), bool)
        rows, cols = np.nonzero(keep)
        marked[cols, best[rows, cols]] = True
        counts = marked.sum(axis=1)
        counts[[len(o) < 2 for o in group]] = 0
        votes[start:start + len(group)] = counts
    return votes


def vote_ranking(query: np.ndarray, others: list[np.ndarray], count: int) -> list[int]:
    """Indices of the ``count`` descriptor sets of ``others`` with the most votes with ``query``, most first
    (ties in the given order)."""
    votes = vote_counts(query, others)
    return [int(k) for k in np.argsort(-votes, kind="stable")[:count]]


def _kmeans(data: np.ndarray, clusters: int, rng: np.random.Generator, iterations: int = 15) -> np.ndarray:
    """Centres of Lloyd's k-means from k-means++ seeds (empty clusters re-seeded at the worst-fit points)."""
    squared = np.einsum("ij,ij->i", data, data)
    centres = [data[rng.integers(len(data))]]
    nearest = squared - 2 * data @ centres[0] + centres[0] @ centres[0]
    for _ in range(1, clusters):
        weights = np.maximum(nearest, 0)
        pick = rng.choice(len(data), p=weights / weights.sum()) if weights.sum() > 0 else rng.integers(len(data))
        centres.append(data[pick])
        nearest = np.minimum(nearest, squared - 2 * data @ data[pick] + data[pick] @ data[pick])
    centres = np.asarray(centres)
    for _ in range(iterations):
        distance = squared[:, None] - 2 * data @ centres.T + np.einsum("ij,ij->i", centres, centres)[None]
        label = distance.argmin(axis=1)
        counts = np.bincount(label, minlength=clusters)
        sums = np.zeros_like(centres)
        np.add.at(sums, label, data)
        worst = np.argsort(-distance[np.arange(len(data)), label])
        for k, c in enumerate(np.flatnonzero(counts == 0)):
            sums[c], counts[c] = data[worst[k]], 1
        centres = sums / counts[:, None]
    return centres


class Vlad:
    """VLAD encoding (vector of locally aggregated descriptors) with a vocabulary learnt from the capture itself."""

    def __init__(self, centres: np.ndarray):
        self.centres = np.asarray(centres, np.float32)

    @classmethod
    def fit(cls, descriptor_sets: list[np.ndarray], clusters: int = VLAD_CLUSTERS, sample: int = 20000,
            seed: int = 0) -> "Vlad":
        """k-means on at most ``sample`` descriptors drawn evenly from all panoramas (fewer centres than
        ``clusters`` where there are fewer than 8 descriptors a centre)."""
        rng = np.random.default_rng(seed)
        sets = [np.asarray(d, np.float32) for d in descriptor_sets if len(d)]
        if not sets:
            raise InputError("retrieval: no panorama has a feature to rank it by")
        data = np.concatenate(sets)
        clusters = max(1, min(clusters, len(data) // 8))
        if len(data) > sample:
            data = data[np.sort(rng.choice(len(data), sample, replace=False))]
        return cls(_kmeans(data.astype(np.float64), clusters, rng))

    def encode(self, descriptors: np.ndarray) -> np.ndarray:
        """One unit vector of ``clusters * D`` entries (zeros for no descriptors)."""
        centres = self.centres
        out = np.zeros(centres.shape, np.float32)
        descriptors = np.asarray(descriptors, np.float32)
        if len(descriptors):
            distance = -2 * descriptors @ centres.T + np.einsum("ij,ij->i", centres, centres)[None]
            label = distance.argmin(axis=1)
            np.add.at(out, label, descriptors - centres[label])
        out /= np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)  # intra-normalisation
        out = (np.sign(out) * np.sqrt(np.abs(out))).ravel()
        return out / max(float(np.linalg.norm(out)), 1e-12)


def vlad_similarity(descriptor_sets: list[np.ndarray], clusters: int = VLAD_CLUSTERS) -> np.ndarray:
    """(N, N) cosine similarities of the panoramas' VLAD vectors (vocabulary from these descriptors)."""
    vlad = Vlad.fit(descriptor_sets, clusters)
    vectors = np.stack([vlad.encode(d) for d in descriptor_sets])
    return vectors @ vectors.T


def similarity(rank_sets: list[np.ndarray], vlad_sets: list[np.ndarray] | None = None, method: str = "vlad",
               shortlist: int = 30) -> np.ndarray:
    """(N, N) symmetric scores of panorama pairs, higher = more alike, ``-inf`` on the diagonal and, for
    ``vlad+votes``, for pairs in neither panorama's VLAD ``shortlist``.

    ``rank_sets``: each panorama's :func:`rank_descriptors` (the votes); ``vlad_sets``: the descriptors VLAD
    aggregates (default ``rank_sets``). ``votes`` matches all pairs; ``vlad`` only encodes; ``vlad+votes`` votes
    on each panorama's ``shortlist`` most VLAD-similar ones (scores: votes + the VLAD similarity, which is below 1,
    to break ties)."""
    if method not in METHODS:
        raise InputError(f"retrieval method {method!r}: choose from {', '.join(METHODS)}")
    if shortlist < 1:
        raise InputError(f"retrieval shortlist {shortlist}: must be at least 1")
    count = len(rank_sets)
    scores = np.full((count, count), -np.inf)
    if count < 2:
        return scores
    if method == "votes":
        for i in range(count - 1):
            scores[i, i + 1:] = scores[i + 1:, i] = vote_counts(rank_sets[i], rank_sets[i + 1:])
        return scores
    vlad = vlad_similarity(vlad_sets if vlad_sets is not None else rank_sets)
    np.fill_diagonal(vlad, -np.inf)
    if method == "vlad":
        return vlad
    for i in range(count):
        todo = [int(j) for j in np.argsort(-vlad[i], kind="stable")[:min(shortlist, count - 1)]
                if not np.isfinite(scores[i, j])]
        scores[i, todo] = scores[todo, i] = vote_counts(rank_sets[i], [rank_sets[j] for j in todo]) + vlad[i, todo]
    return scores


def top_k_pairs(scores: np.ndarray, k: int, exclude: set[tuple[int, int]] | None = None) -> list[tuple[int, int]]:
    """Each panorama's ``k`` best-scored others (finite scores only, pairs in ``exclude`` skipped), symmetrised
    and de-duplicated: (i, j) with i < j, sorted; at most ``k`` times the panoramas."""
    if k < 1:
        raise InputError(f"--top-k {k}: must be at least 1")
    exclude = exclude or set()
    pairs = set()
    for i in range(len(scores)):
        taken = 0
        for j in np.argsort(-scores[i], kind="stable"):
            if taken == k or not np.isfinite(scores[i, j]):
                break
            pair = (min(i, int(j)), max(i, int(j)))
            if i != j and pair not in exclude:
                pairs.add(pair)
                taken += 1
    return sorted(pairs)
