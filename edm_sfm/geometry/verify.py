"""Two-view verification that can say no: is a pair's relative pose geometry, or a fit to matches of two
unrelated panoramas?

:func:`relative_pose` finds the model (essential or rotation-only) with the most inliers; a matcher that always
returns thousands of matches (a dense one, EDM) gives it a model with hundreds of inliers on any pair. The
verdict of :func:`verify_pose` works on the matches and the pose only (any matcher), in this order; the first
test that fails names the reason:

1. **support**: the solver found a model with at least ``min_inliers`` inliers, and, where the matcher's scores
   are match probabilities (``probabilities``: LightGlue's, see ``matching.base.verify_traits``), inliers whose
   probabilities add up to ``min_inliers``: as much evidence as that many sure matches (on the 264 pairs of the
   empty-home test tours at 2048 wide, 9 of the 11 wrong poses `aliked` got verified had less, and 3 of the 86
   right ones);
2. **chance** (a-contrario): the same RANSAC, run on the same matches with B's ends shuffled (pairing destroyed,
   the distribution of bearings kept), ``null_trials`` times. The inliers the best of those collects is what this
   threshold and this many matches give by chance; the pose of a sparse matcher (SIFT, ALIKED + LightGlue: false
   matches independent, like shuffled ones) must collect ``sparse_lift`` times as many. A dense matcher's false
   matches are not independent (a smooth warp between unrelated rooms is locally coherent) and collect several
   times the shuffled count, so for a dense matcher (``dense=True``: EDM, see ``matching.base.is_dense``) the factor
   is ``min_lift``, rising to ``dense_lift`` where chance is large;
3. **spread**: the inliers cover at least ``min_coverage`` of the sphere in *both* images (equal-area cells of a
   coarse grid; for a dense matcher rising to ``dense_coverage`` where chance is large, as above), so a pose
   fitted to a patch of coincidental matches (or to a cluster at the epipoles) fails. Where ``weak_coverage`` is
   set (off by default; :mod:`edm_sfm.sfm.group_join` sets it when it solves failed pairs again), a sparse pose
   that fails this bar alone, on at least that share of the sphere and above chance, is *weak* (a doorway pair, or
   a coincidence): not verified, a candidate where only several that agree count.

The null is the costly part (a 5-point RANSAC per shuffle: most of SIFT's matching time), so what cannot change
the verdict is skipped: a sparse matcher's spread, whose bar does not depend on chance, is tested before it;
the shuffles stop at the first one that already fails the pose (then ``chance_inliers`` is a lower bound);
and a sparse pose far above any chance count skips the null altogether. A model fitted to shuffled matches
holds its own sample (5) and the matches that fall in its threshold band by chance (the band is
``sin(threshold)`` of the sphere), and RANSAC's choice of the best of many models adds to that: on the 300
posed pairs of ``edm-sfm bench sift``'s six textureless tours the null stayed below 2.5x ``5 + n sin(threshold)``
(median 1.4x), and on 18 posed real pairs (the stella and SPHORB outdoor pairs, six CC0 Poly Haven panoramas
against turned copies; SIFT and ALIKED at 1024 wide) below 1.3x. A pose with ``null_skip`` times that count, times
``sparse_lift``, passes the chance test without it (``stats["chance_bound"]`` instead of ``chance_inliers``).

The thresholds were chosen on ``edm-sfm bench verify`` (SIFT and EDM; rendered walk-throughs, Replica and CC0
panoramas), the same pairs its figures are measured on: there is no held-out set yet.

The accepted status is the solver's ("ok" with a baseline, or "pure_rotation"); a rejected pair is "failed".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..sphere import unit_masked
from .ransac import ransac
from .two_view import (RelativePose, eight_point, epipolar_sin2, five_point_ransac, kabsch, relative_pose,
                       rotation_sin2)
from .upright import upright_relative_pose


@dataclass
class VerifyOptions:
    """Thresholds of :func:`verify_pose` (chosen on ``edm-sfm bench verify``)."""

    min_inliers: int = 15
    sparse_lift: float = 2.0  # inliers / the best inlier count of shuffled matches, for a sparse matcher
    # inliers / the best inlier count of shuffled matches: min_lift where chance is small (few matches: the
    # shuffled null is what false matches give), rising to dense_lift where chance reaches dense_chance (a dense
    # matcher's false matches are correlated, and collect up to ~7x the shuffled count: measured on 131 unrelated
    # pairs with EDM)
    min_lift: float = 2.5
    dense_lift: float = 8.0
    dense_chance: int = 50
    null_trials: int = 3  # shuffles
    null_iterations: int = 1000  # RANSAC hypotheses per shuffle
    null_skip: float = 4.0  # a sparse pose with sparse_lift x this x (5 + n sin(threshold)) inliers skips the null
    min_coverage: float = 0.09  # fraction of the sphere's cells holding an inlier, in each image (7 of 72) ...
    dense_coverage: float = 0.12  # ... rising to this (9 of 72) where chance reaches dense_chance
    grid_bands: int = 6  # equal-area grid: bands uniform in y = sin(latitude), 2 x as many sectors (72 cells)
    seed: int = 0
    # the essential solver of relative_pose: the 5-point one finds poses at lower inlier ratios (a weak sparse
    # pair), but on a dense matcher's locally coherent false matches it also fits far larger patches than the
    # 8-point one, which the dense thresholds above were chosen with (bench verify, EDM: 26 of 143 unrelated
    # pairs accepted with it, 1 with the 8-point solver)
    sparse_solver: str = "five-point"
    dense_solver: str = "eight-point"
    # with both panoramas' gravity (edm_sfm.geometry.gravity) a sparse pair whose free pose fails gets its upright
    # pose (a yaw and a baseline, edm_sfm.geometry.upright) verified instead, on the same bars with the upright
    # solver's own chance level; the free pose stays where it passes (on the 1024 empty homes the upright one alone
    # lost 2.6 AUC@5 to the gravity's own error), and a lower coverage bar let a wrong pair of two rooms that look
    # alike through (24 inliers on 6 % of the sphere, 3.4x chance, its baseline 82° off)
    upright: bool = True
    # a sparse pose that fails the coverage bar alone, with inliers on at least this share of the sphere and
    # sparse_lift x chance, is *weak* (``Verdict.weak``): not verified, but a candidate for joining groups of
    # panoramas that no verified pair connects, where several agree on one placement (edm_sfm.sfm.group_join asks
    # for 0.04: doorway pairs cover 6-8 % of the sphere on the empty-home tours). 1.0: off (the null it needs is
    # not computed)
    weak_coverage: float = 1.0


@dataclass
class Verdict:
    """``accepted``; ``status`` for the database ("ok", "pure_rotation" or "failed"); ``reason``, one line
    ("ok: 812 inliers, ..." or "failed: inliers cover 4 % of the sphere"); ``stats``, the numbers tested;
    ``weak``: failed on the coverage bar alone (``VerifyOptions.weak_coverage``), a candidate for joining groups."""

    accepted: bool
    status: str
    reason: str
    stats: dict = field(default_factory=dict)
    weak: bool = False


def sphere_coverage(bearings: np.ndarray, bands: int = 6) -> float:
    """Fraction of the sphere's area in the cells (equal-area grid of ``bands`` x ``2 bands``) that hold a bearing."""
    b, valid = unit_masked(np.asarray(bearings, dtype=np.float64).reshape(-1, 3))
    b = b[valid]
    if not len(b):
        return 0.0
    band = np.clip(((b[:, 1] + 1.0) * 0.5 * bands).astype(int), 0, bands - 1)
    sector = np.clip(((np.arctan2(b[:, 0], b[:, 2]) + math.pi) / (2 * math.pi) * 2 * bands).astype(int),
                     0, 2 * bands - 1)
    return len(np.unique(band * 2 * bands + sector)) / (2 * bands * bands)


def chance_inliers(bearings_a: np.ndarray, bearings_b: np.ndarray, max_error_deg: float, rotation_only: bool,
                   trials: int = 3, iterations: int = 1000, seed: int = 0, solver: str = "five-point",
                   stop_at: int | None = None, gravity: tuple | None = None) -> int:
    """The most inliers the solver's RANSAC (rotation-only, or the essential model's ``solver``, as in
    :func:`relative_pose`) finds on ``trials`` shufflings of B's bearings against A's: what the threshold gives by
    chance. The stronger the solver, the more it finds by chance too (the 5-point one about twice the 8-point's
    on a hundred matches), so the null must use the solver the pose came from. ``stop_at``: return as soon as
    a shuffling reaches this many (the verdict is known: the maximum only grows). ``solver="upright"`` needs
    ``gravity``, both panoramas' (the upright solver's own null)."""
    ba, va = unit_masked(np.asarray(bearings_a, dtype=np.float64).reshape(-1, 3))
    bb, vb = unit_masked(np.asarray(bearings_b, dtype=np.float64).reshape(-1, 3))
    ba, bb = ba[va & vb], bb[va & vb]
    size = 2 if rotation_only else 8
    if len(ba) <= size:
        return 0
    thr = math.radians(max_error_deg)
    thr2 = math.sin(thr) ** 2
    rng = np.random.default_rng(seed)
    best = 0
    for trial in range(trials):
        shuffled = bb[rng.permutation(len(bb))]
        if rotation_only:
            _, mask, _ = ransac(kabsch, rotation_sin2, ba, shuffled, 2, thr2, 0.9999, iterations, rng)
        elif solver == "upright":
            mask = upright_relative_pose(ba, shuffled, gravity[0], gravity[1], max_error_deg, 0, iterations,
                                         seed + trial).inliers
        elif solver == "five-point":
            _, _, mask = five_point_ransac(ba, shuffled, thr, thr2, 0.9999, iterations, seed + trial)
        else:
            _, mask, _ = ransac(eight_point, epipolar_sin2, ba, shuffled, 8, thr2, 0.9999, iterations, rng)
        best = max(best, int(mask.sum()))
        if stop_at is not None and best >= stop_at:
            break
    return best


def chance_bound(matches: int, max_error_deg: float, sample: int = 5) -> float:
    """``sample + matches sin(threshold)``: a model's own sample and the matches that fall in its threshold band
    by chance; the shuffled null of :func:`chance_inliers` stays below 2.5x this (see the module docstring)."""
    return sample + matches * math.sin(math.radians(max_error_deg))


def _dense_share(chance: int, options: VerifyOptions) -> float:
    """0 for few chance inliers (independent false matches) rising linearly to 1 at ``dense_chance``."""
    return min(1.0, chance / max(options.dense_chance, 1))


def required_lift(chance: int, options: VerifyOptions, dense: bool = True) -> float:
    """The factor over the chance inliers a pose needs: ``sparse_lift`` for a sparse matcher; for a dense one
    ``min_lift`` rising linearly to ``dense_lift`` at ``dense_chance`` chance inliers."""
    if not dense:
        return options.sparse_lift
    return options.min_lift + (options.dense_lift - options.min_lift) * _dense_share(chance, options)


def rejecting_chance(inliers: int, options: VerifyOptions, dense: bool = True) -> int:
    """The fewest chance inliers at which a pose with ``inliers`` fails the chance test (``inliers`` below
    :func:`required_lift` times them; the lift never falls as chance grows, so every larger count fails too)."""
    return next((c for c in range(1, inliers + 1) if inliers < required_lift(c, options, dense) * c), inliers + 1)


def required_coverage(chance: int, options: VerifyOptions, dense: bool = True) -> float:
    """The sphere fraction the inliers must cover in each image: ``min_coverage``, for a dense matcher rising to
    ``dense_coverage``."""
    share = _dense_share(chance, options) if dense else 0.0
    return options.min_coverage + (options.dense_coverage - options.min_coverage) * share


def _above_chance(pose: RelativePose, bearings_a: np.ndarray, bearings_b: np.ndarray, max_error_deg: float,
                  options: VerifyOptions, dense: bool, stats: dict) -> bool:
    """The chance test: ``pose``'s inliers against the shuffled null (``chance_inliers`` and ``lift`` go into
    ``stats``). The null stops at the first shuffling that already fails the pose: the same verdict, sooner."""
    k = pose.num_inliers
    chance = chance_inliers(bearings_a, bearings_b, max_error_deg, pose.status == "pure_rotation", options.null_trials,
                            options.null_iterations, options.seed, pose.info.get("solver", "eight-point"),
                            stop_at=rejecting_chance(k, options, dense), gravity=pose.info.get("gravity"))
    stats["chance_inliers"] = chance
    stats["lift"] = round(k / max(chance, 1), 2)
    return k >= required_lift(chance, options, dense) * max(chance, 1)


def verify_pose(pose: RelativePose, bearings_a: np.ndarray, bearings_b: np.ndarray, max_error_deg: float,
                options: VerifyOptions | None = None, dense: bool = False,
                probabilities: np.ndarray | None = None) -> Verdict:
    """The verdict on a pose from :func:`relative_pose` of these bearings (N, 3) at this threshold; ``dense``:
    the matches come from a dense matcher (correlated false matches, see the module docstring);
    ``probabilities`` (N,): each match's probability, where the matcher gives one."""
    options = options or VerifyOptions()
    n, k = len(bearings_a), pose.num_inliers
    stats: dict = {"matches": n, "inliers": k, "inlier_ratio": round(k / max(n, 1), 4), "solver": pose.status}
    if pose.status == "failed" or k < options.min_inliers:
        why = pose.info.get("reason") if pose.status == "failed" else None
        why = why or f"{k} inliers, fewer than {options.min_inliers}"
        return Verdict(False, "failed", f"failed: {why}", stats)
    if probabilities is not None:
        evidence = float(np.asarray(probabilities, np.float64)[pose.inliers].sum())
        stats["inlier_probability_sum"] = round(evidence, 2)
        if evidence < options.min_inliers:
            return Verdict(False, "failed", f"failed: {k} inliers worth {evidence:.1f} sure matches, fewer than "
                           f"{options.min_inliers}", stats)

    ba, bb = np.asarray(bearings_a)[pose.inliers], np.asarray(bearings_b)[pose.inliers]
    coverage = min(sphere_coverage(ba, options.grid_bands), sphere_coverage(bb, options.grid_bands))
    stats["coverage"] = round(coverage, 4)
    upright = pose.info.get("solver") == "upright"
    if upright:
        stats["solver"] = "upright"
    if not dense:
        if coverage < options.min_coverage:  # a sparse matcher's bar does not depend on chance
            failed = Verdict(False, "failed", f"failed: inliers cover {100 * coverage:.0f} % of the sphere", stats)
            if coverage >= options.weak_coverage and pose.status == "ok":  # weak if above chance (the null)
                failed.weak = _above_chance(pose, bearings_a, bearings_b, max_error_deg, options, False, stats)
            return failed
        bound = chance_bound(n, max_error_deg)
        if k >= options.sparse_lift * options.null_skip * bound:
            stats["chance_bound"], stats["lift"] = round(bound, 1), round(k / bound, 2)
            return Verdict(True, pose.status, f"{pose.status}: {k} inliers ({100 * k / max(n, 1):.0f} %, "
                           f"{stats['lift']:.0f}x the chance bound), covering {100 * coverage:.0f} % of the sphere",
                           stats)

    if not _above_chance(pose, bearings_a, bearings_b, max_error_deg, options, dense, stats):
        chance, lift = stats["chance_inliers"], required_lift(stats["chance_inliers"], options, dense)
        return Verdict(False, "failed", f"failed: {k} inliers not above chance ({chance} or more for shuffled "
                       f"matches, {lift:.1f}x needed)", stats)
    chance = stats["chance_inliers"]
    if coverage < required_coverage(chance, options, dense):
        return Verdict(False, "failed", f"failed: inliers cover {100 * coverage:.0f} % of the sphere", stats)
    return Verdict(True, pose.status, f"{pose.status}: {k} inliers ({100 * k / max(n, 1):.0f} %, {stats['lift']:.0f}x "
                   f"chance), covering {100 * coverage:.0f} % of the sphere", stats)


def usable_gravity(gravity: tuple | None) -> bool:
    """Both panoramas of a pair have a gravity (a finite 3-vector each; NaN marks one that was looked for and not
    found)."""
    return gravity is not None and all(g is not None and np.all(np.isfinite(g)) for g in gravity)


def verify_matches(bearings_a: np.ndarray, bearings_b: np.ndarray, scores: np.ndarray | None, max_error_deg: float,
                   min_inliers: int = 15, options: VerifyOptions | None = None,
                   dense: bool = False, probabilities: bool = False,
                   gravity: tuple | None = None) -> tuple[RelativePose, Verdict]:
    """:func:`relative_pose`, then :func:`verify_pose` on it (``dense`` and ``probabilities``: what the matcher's
    matches are, ``edm_sfm.matching.base.verify_traits(matcher)``). ``scores`` (the matcher's) are summarised in
    the statistics, and with ``probabilities`` they are match probabilities that the support test weighs.
    ``gravity``: both panoramas' gravity in their camera frames, if known: a sparse pair whose free pose fails is
    then verified on its upright pose (``VerifyOptions.upright``)."""
    options = options or VerifyOptions(min_inliers=min_inliers)
    pose = relative_pose(bearings_a, bearings_b, max_error_deg=max_error_deg, min_inliers=options.min_inliers,
                         solver=options.dense_solver if dense else options.sparse_solver)
    weights = scores if probabilities and scores is not None and len(scores) == len(bearings_a) else None
    verdict = verify_pose(pose, bearings_a, bearings_b, max_error_deg, options, dense, weights)
    if (not verdict.accepted and not dense and pose.status != "pure_rotation" and options.upright
            and usable_gravity(gravity)):
        upright = upright_relative_pose(bearings_a, bearings_b, gravity[0], gravity[1], max_error_deg,
                                        options.min_inliers)
        if upright.status == "ok":
            upright.info["gravity"] = gravity
            upright_verdict = verify_pose(upright, bearings_a, bearings_b, max_error_deg, options, dense, weights)
            if upright_verdict.accepted or upright_verdict.weak:  # the upright pose is the better-conditioned one
                pose, verdict = upright, upright_verdict
    if scores is not None and len(scores) and pose.num_inliers:
        verdict.stats["median_inlier_score"] = round(float(np.median(np.asarray(scores)[pose.inliers])), 4)
    return pose, verdict


def failure_kind(reason: str) -> str:
    """A failure reason with its numbers as N ("failed: inliers cover 3 % of the sphere" -> "inliers cover N % of
    the sphere"), for counting reasons over many pairs."""
    text = reason.removeprefix("failed:").split("(")[0]
    return " ".join("N" if any(c.isdigit() for c in w) else w for w in text.split())
