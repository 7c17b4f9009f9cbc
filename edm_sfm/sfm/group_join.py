"""Joining groups of panoramas that no verified pair connects, through failed pairs that agree on one placement.

Two rooms seen through a doorway share a patch of the sphere: their pairs' inliers cover 6-8 % of it, below the
verifier's bar (9 %, which a wrong pair of two rooms that look alike can pass at lower coverage), so the verified
pairs leave such a tour in groups. The matches of every failed pair are kept (:mod:`edm_sfm.sfm.weak_pairs`); for
the pairs between two groups the pose is solved again without the matches near either nadir (the floor round the
tripod, which the other panorama sees from metres away if at all, and whose repeated texture pulls the pose of a
doorway pair off) with the upright solver (both panoramas need a gravity). A pose the verifier accepts or finds
*weak* (its coverage bar alone failed, ``VerifyOptions.weak_coverage``) whose baseline is level (a tripod keeps
the camera at one height, as the camera-height resection assumes) is a candidate. One candidate is no evidence;
several that place one group against the other the same way are: a wrong pair's baseline points anywhere (on the
look-alike rooms of the empty-home tours, 30-130° off), so wrong pairs rarely agree.

For two groups A and B (connected components of the verified view graph, after the mapper's rotation-cycle
check), each group's own frame comes from its verified pairs (rotation averaging and translation recovery, as in
the gtsam mapper); a candidate (a in A, b in B) then says how B's frame sits in A's: a rotation ``Q`` (from its
relative rotation) and the direction from a's centre to b's. A placement (``Q``, scale ``s``, shift ``t``:
``X_A = s Q X_B + t``) is hypothesised from every three candidates that agree on ``Q``, refitted on the candidates
it explains (rotation within ``rotation_deg``, direction within ``direction_deg``) and kept with the most of them.
A level direction constrains one horizontal offset, so 2 candidates fix a single panorama's place and 3 a group's
(shift and scale): their agreement says nothing, and the join needs ``min_extra`` more (3 and 4 in all), and no
placement that puts B elsewhere with as many (or with enough of the other candidates). Then those pairs are
written into the database as verified pairs (their inliers, their pose), and the groups are one. Repeated until
no two groups join; every mapper then sees them joined.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from itertools import combinations

import numpy as np
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from .. import sphere
from ..colmap.database import ErpDatabase, PairGeometry
from ..colmap.quantize import KeypointQuantizer
from ..geometry.so3 import rotation_angle_deg, skew
from ..geometry.verify import VerifyOptions, usable_gravity, verify_matches
from . import rotations as rot
from . import translations as trans
from . import weak_pairs
from .view_graph import ViewGraph, components, load_view_graph, prune_by_cycles

log = logging.getLogger(__name__)


@dataclass
class JoinOptions:
    """When failed pairs join two groups (chosen on the empty-home tours, see the module docstring)."""

    # candidates that must agree on one placement beyond those that fix it: with level baselines a direction
    # constrains one horizontal offset, so a single panorama's position takes 2 and a group's shift and scale 3
    # (three level candidates always fit some placement of a group: their agreement is no evidence)
    min_extra: int = 1
    rotation_deg: float = 3.0  # a candidate's rotation and the placement's
    direction_deg: float = 5.0  # a candidate's baseline direction and the placement's
    min_inliers: int = 15  # of the view graph and of a candidate's pose (reconstruct passes its --min-inliers)
    cycle_max_error_deg: float = 3.0  # the rotation-cycle check of the view graph (as the gtsam mapper's)
    nadir_deg: float = 30.0  # matches this close to either panorama's nadir are left out of a candidate's pose
    weak_coverage: float = 0.04  # a candidate's inliers cover at least this share of the sphere in each panorama
    # a candidate's baseline is within this of level in both panoramas' gravity: a tripod keeps the camera at one
    # height (as the camera-height resection assumes), and on the empty-home tours the right candidates were
    # within 3.9°, 41 of 50 wrong ones between two homes and 29 of 33 between a tour's rooms beyond 5° (in b's gravity)
    max_elevation_deg: float = 5.0


@dataclass
class Candidate:
    """A failed pair's pose solved again (``cam_b_from_cam_a``) and its inliers (indices into its matches)."""

    pair: weak_pairs.WeakPair
    rotation: np.ndarray
    translation: np.ndarray
    inliers: np.ndarray

    def seen_from(self, image: int) -> Candidate:
        """The candidate with ``image`` as its ``a``."""
        if image == self.pair.a:
            return self
        return Candidate(self.pair.swapped(), self.rotation.T, -self.rotation.T @ self.translation, self.inliers)


def solve_candidate(pair: weak_pairs.WeakPair, size_a: tuple[int, int], size_b: tuple[int, int],
                    options: JoinOptions) -> Candidate | None:
    """A failed pair's pose from its matches away from the nadirs (both panoramas need a gravity: the upright pose
    where the free one fails), if the verifier accepts it or finds it weak and its baseline is level."""
    keep = np.ones(len(pair.points_a), bool)
    for points, (_, height) in ((pair.points_a, size_a), (pair.points_b, size_b)):
        latitude = (points[:, 1] / height - 0.5) * 180.0  # degrees, positive downwards
        keep &= latitude < 90.0 - options.nadir_deg
    gravity = (pair.gravity_a, pair.gravity_b)
    if keep.sum() < options.min_inliers or not usable_gravity(gravity):
        return None
    bearings_a = sphere.pixel_to_bearing(pair.points_a[keep], *size_a)
    bearings_b = sphere.pixel_to_bearing(pair.points_b[keep], *size_b)
    verify_options = VerifyOptions(min_inliers=options.min_inliers, weak_coverage=options.weak_coverage)
    pose, verdict = verify_matches(bearings_a, bearings_b, None, pair.max_error_deg, options=verify_options,
                                   gravity=gravity)
    if not (verdict.accepted or verdict.weak) or pose.status != "ok":
        return None
    if baseline_elevation_deg(pose.rotation, pose.translation, *gravity) > options.max_elevation_deg:
        return None
    return Candidate(pair, pose.rotation, pose.translation, np.flatnonzero(keep)[pose.inliers])


def baseline_elevation_deg(rotation: np.ndarray, translation: np.ndarray, gravity_a: np.ndarray,
                           gravity_b: np.ndarray) -> float:
    """How far the baseline of ``x_b = R x_a + t`` is from level, the larger of the angles in a's and b's gravity."""
    in_b = translation / np.linalg.norm(translation)  # b -> a, in b's frame
    in_a = rotation.T @ in_b
    return max(math.degrees(math.asin(min(1.0, abs(float(g @ d) / np.linalg.norm(g)))))
               for g, d in ((gravity_a, in_a), (gravity_b, in_b)))


@dataclass
class _Frame:
    """A group's own frame: ``cam_from_world`` rotations and centres (arbitrary scale) of its images."""

    rotations: dict[int, np.ndarray]
    centres: dict[int, np.ndarray]


@dataclass
class _Cue:
    """What one candidate (a in group A, b in group B) says about B's frame in A's."""

    candidate: Candidate
    q: np.ndarray  # B's world -> A's world rotation
    direction: np.ndarray  # unit, A's world: from a's centre to b's
    centre_a: np.ndarray  # in A's frame
    centre_b: np.ndarray  # in B's frame


@dataclass
class Placement:
    """B's frame in A's (``X_A = scale Q X_B + shift``) and the cues that agree with it."""

    q: np.ndarray
    scale: float
    shift: np.ndarray
    cues: list[int]


def group_frame(graph: ViewGraph, nodes: set[int]) -> _Frame:
    """The frame of one group from its verified pairs; a single panorama is its own frame."""
    if len(nodes) == 1:
        (node,) = nodes
        return _Frame({node: np.eye(3)}, {node: np.zeros(3)})
    edges = {e: edge for e, edge in graph.edges.items() if e[0] in nodes and e[1] in nodes}
    sub = ViewGraph(graph.names, graph.sizes, graph.keypoints, edges)
    rotations, _ = rot.average_rotations(sub)
    if not any(edge.has_baseline for edge in sub.edges.values()):
        return _Frame(rotations, {})
    centres, _ = trans.recover_positions(sub, rotations)
    return _Frame(rotations, centres)


def _cue(candidate: Candidate, frame_a: _Frame, frame_b: _Frame) -> _Cue | None:
    """The cue of a candidate oriented a in A, b in B; None where a frame lacks one of its images."""
    a, b = candidate.pair.a, candidate.pair.b
    if a not in frame_a.centres or b not in frame_b.centres:
        return None
    rotation_b = candidate.rotation @ frame_a.rotations[a]  # b's cam_from_world in A's world
    q = rotation_b.T @ frame_b.rotations[b]
    direction = -rotation_b.T @ candidate.translation
    return _Cue(candidate, q, direction / np.linalg.norm(direction), frame_a.centres[a], frame_b.centres[b])


def _fit(cues: list[_Cue]) -> tuple[np.ndarray, float, np.ndarray]:
    """The placement that best explains these cues: ``Q`` their rotations' mean, then scale and shift by linear
    least squares on ``direction x (c_a - (s Q c_b + t)) = 0``."""
    q = Rotation.from_matrix(np.stack([c.q for c in cues])).mean().as_matrix()
    rows, rhs = [], []
    for c in cues:
        d = skew(c.direction)
        rows.append(np.column_stack([d @ (q @ c.centre_b), d]))
        rhs.append(d @ c.centre_a)
    a, b = np.vstack(rows), np.concatenate(rhs)
    if len({c.candidate.pair.a for c in cues}) == 1:  # rays from one panorama of A: B's scale about it is free
        return q, 1.0, np.linalg.lstsq(a[:, 1:], b - a[:, 0], rcond=None)[0]
    solution = np.linalg.lstsq(a, b, rcond=None)[0]
    return q, float(solution[0]), solution[1:]


def _agreeing(cues: list[_Cue], q: np.ndarray, scale: float, shift: np.ndarray, options: JoinOptions) -> list[int]:
    """The cues within the rotation and direction tolerances of a placement."""
    out = []
    for k, c in enumerate(cues):
        if rotation_angle_deg(c.q, q) > options.rotation_deg:
            continue
        baseline = scale * q @ c.centre_b + shift - c.centre_a
        norm = np.linalg.norm(baseline)
        if norm < 1e-9:
            continue
        cos = float(np.clip(baseline @ c.direction / norm, -1.0, 1.0))
        if math.degrees(math.acos(cos)) <= options.direction_deg:
            out.append(k)
    return out


def _placements(cues: list[_Cue], options: JoinOptions) -> list[Placement]:
    """Every distinct placement that three cues agreeing on their rotation propose (two fix the four unknowns
    exactly, so their noise reaches the third unchecked), refitted on its agreeing cues; most cues first."""
    found: dict[tuple[int, ...], Placement] = {}
    close = np.array([[rotation_angle_deg(a.q, b.q) <= 2 * options.rotation_deg for b in cues] for a in cues])
    for i, j, k in combinations(range(len(cues)), 3):
        if not (close[i, j] and close[i, k] and close[j, k]):
            continue
        support = [i, j, k]
        q, scale, shift = _fit([cues[m] for m in support])
        agreeing = _agreeing(cues, q, scale, shift, options)
        if not set(support) <= set(agreeing):
            continue
        for _ in range(10):  # refit on the agreeing cues until they stop changing
            if agreeing == support:
                break
            support = agreeing
            q, scale, shift = _fit([cues[m] for m in support])
            agreeing = _agreeing(cues, q, scale, shift, options)
            if len(agreeing) < 3:
                break
        mirrored = scale <= 0 and len({cues[m].candidate.pair.b for m in agreeing}) > 1  # B's shape turned inside out
        if len(agreeing) >= 3 and not mirrored and tuple(agreeing) not in found:
            found[tuple(agreeing)] = Placement(q, scale, shift, agreeing)
    return sorted(found.values(), key=lambda p: -len(p.cues))


def needed_candidates(group_size: int, options: JoinOptions) -> int:
    """How many candidates must agree to place a group of ``group_size`` panoramas (see ``JoinOptions.min_extra``)."""
    return (2 if group_size == 1 else 3) + options.min_extra


def best_placement(cues: list[_Cue], needed: int, options: JoinOptions) -> tuple[Placement | None, str]:
    """The placement of B in A that at least ``needed`` cues support, or None, with why (one line)."""
    placements = _placements(cues, options)
    if not placements:
        return None, f"no three of {len(cues)} candidates agree on one placement"
    if len(placements[0].cues) < needed:
        return None, f"at most {len(placements[0].cues)} of {len(cues)} candidates agree (need {needed})"
    best = placements[0]
    for rival in placements[1:]:
        disjoint = not set(rival.cues) & set(best.cues)
        if (len(rival.cues) == len(best.cues) or disjoint and len(rival.cues) >= needed) \
                and _apart(best, rival, cues):
            return None, (f"two placements each explain {len(best.cues)} and {len(rival.cues)} of {len(cues)} "
                          "candidates (ambiguous)")
    return best, f"{len(best.cues)} of {len(cues)} candidates agree"


def _apart(first: Placement, second: Placement, cues: list[_Cue], share: float = 0.2) -> bool:
    """Whether two placements put B's panoramas (those of the cues) in different places: further apart than
    ``share`` of the median baseline of the first's cues."""
    centres = np.stack([c.centre_b for c in cues])
    one = first.scale * centres @ first.q.T + first.shift
    two = second.scale * centres @ second.q.T + second.shift
    baselines = [np.linalg.norm(one[k] - cues[k].centre_a) for k in first.cues]
    return bool(np.max(np.linalg.norm(one - two, axis=1)) > share * np.median(baselines))


def _verified_graph(database_path, options: JoinOptions) -> ViewGraph:
    graph = load_view_graph(database_path, options.min_inliers)
    prune_by_cycles(graph, options.cycle_max_error_deg)
    return graph


def _groups(graph: ViewGraph) -> list[set[int]]:
    """The connected groups of the verified pairs, the panoramas with none each a group of one; largest first."""
    groups = components(graph)
    alone = set(graph.names) - set().union(*groups) if groups else set(graph.names)
    return sorted(groups + [{n} for n in sorted(alone)], key=lambda g: (-len(g), min(g)))


def _write(db: ErpDatabase, quantizer: KeypointQuantizer, candidate: Candidate) -> None:
    """A candidate into the database as a verified pair (its inliers quantised into keypoints, its pose)."""
    pair, inliers = candidate.pair, candidate.inliers
    matches = quantizer.add_pair(pair.a, pair.b, pair.points_a[inliers], pair.points_b[inliers], pair.scores[inliers])
    db.set_keypoints(pair.a, quantizer.keypoints(pair.a))
    db.set_keypoints(pair.b, quantizer.keypoints(pair.b))
    db.write_pair(pair.a, pair.b, matches, PairGeometry.from_pose("ok", candidate.rotation, candidate.translation,
                                                                 matches))


def _names(graph: ViewGraph, group: set[int]) -> str:
    return ",".join(sorted(graph.names[n] for n in group))


def join_groups(database_path, cell_size: float = 2.0, options: JoinOptions | None = None,
                progress: bool = False) -> dict:
    """Join the database's groups through agreeing failed pairs (see the module docstring); returns counts for the
    report: ``groups_before``, ``groups_after``, ``pairs_joined`` and one line per join tried (``attempts``).
    Each failed pair between two groups costs about a second (its pose and the verifier's chance level)."""
    options = options or JoinOptions()
    folder = weak_pairs.folder_of(database_path)
    if not weak_pairs.files(folder):
        return {"pairs_joined": 0, "attempts": []}
    graph = _verified_graph(database_path, options)
    pairs = weak_pairs.load(folder, graph.names)
    groups = _groups(graph)
    stats = {"groups_before": len(groups), "groups_after": len(groups), "pairs_joined": 0, "attempts": []}
    solved: dict[tuple[int, int], Candidate | None] = {}  # each pair's pose is solved once
    tried: set[tuple[frozenset, frozenset]] = set()
    while len(groups) > 1:
        group_of = {n: k for k, g in enumerate(groups) for n in g}
        between: dict[tuple[int, int], list[weak_pairs.WeakPair]] = {}
        for pair in pairs:
            ga, gb = group_of.get(pair.a), group_of.get(pair.b)
            if ga is not None and gb is not None and ga != gb:
                between.setdefault((min(ga, gb), max(ga, gb)), []).append(pair)  # the larger group (lower index): A
        chosen = None
        for (ka, kb), found in sorted(between.items(), key=lambda kv: -len(kv[1])):
            key = (frozenset(groups[ka]), frozenset(groups[kb]))
            needed = needed_candidates(len(groups[kb]), options)
            if len(found) < needed or key in tried:
                continue
            tried.add(key)
            todo = [pair for pair in found if (pair.a, pair.b) not in solved]
            for pair in tqdm(todo, desc="joining groups (failed pairs' poses)", unit="pair", disable=not progress):
                solved[(pair.a, pair.b)] = solve_candidate(pair, graph.sizes[pair.a], graph.sizes[pair.b], options)
            candidates = [c.seen_from(c.pair.a if group_of[c.pair.a] == ka else c.pair.b)
                          for c in (solved[(p.a, p.b)] for p in found) if c is not None]
            frame_a, frame_b = group_frame(graph, groups[ka]), group_frame(graph, groups[kb])
            cues = [c for c in (_cue(c, frame_a, frame_b) for c in candidates) if c is not None]
            placement, why = best_placement(cues, needed, options)
            stats["attempts"].append(f"{_names(graph, groups[kb])} -> {_names(graph, groups[ka])}: "
                                     f"{len(found)} failed pairs, {len(cues)} with a pose: {why}")
            if placement is not None:
                chosen = [cues[k].candidate for k in placement.cues]
                break
        if chosen is None:
            break
        _write_all(database_path, cell_size, chosen)
        graph = _verified_graph(database_path, options)
        if len(_groups(graph)) == len(groups):  # the written pairs lost inliers to quantisation or the cycle check
            _unwrite(database_path, chosen)
            stats["attempts"][-1] += "; written, but the groups stay apart (undone)"
            graph = _verified_graph(database_path, options)
            continue
        log.info("joined two groups through %d failed pairs: %s", len(chosen),
                 ", ".join(f"{c.pair.name_a}-{c.pair.name_b}" for c in chosen))
        stats["pairs_joined"] += len(chosen)
        groups = _groups(graph)
        stats["groups_after"] = len(groups)
    return stats


def _write_all(database_path, cell_size: float, chosen: list[Candidate]) -> None:
    """Write a join's candidates as verified pairs: all or (on an error) none, since one alone would be a verified
    pair that no agreement vouches for."""
    try:
        with ErpDatabase(database_path) as db:
            quantizer = KeypointQuantizer.from_database(db, cell_size)
            with db.transaction():
                for candidate in chosen:
                    _write(db, quantizer, candidate)
    except BaseException:
        _unwrite(database_path, chosen)
        raise


def _unwrite(database_path, chosen: list[Candidate]) -> None:
    """The candidates' pairs back to failed (tried, no matches, no geometry)."""
    with ErpDatabase(database_path) as db:
        for candidate in chosen:
            db.write_pair(candidate.pair.a, candidate.pair.b, np.zeros((0, 2), np.uint32))
