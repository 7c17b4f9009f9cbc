"""Pairs by retrieval: on the panoramas of two small rendered scenes the pairs that overlap rank above those that
do not, a turned copy of a panorama ranks first, ``--pairs retrieval`` keeps at most K pairs per panorama,
``--loops`` adds pairs beyond the window, and bad values are one-line errors."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest

from edm_sfm import sphere
from edm_sfm.cli import main
from edm_sfm.data.generate import SynthConfig, read_pairs, render_scene
from edm_sfm.errors import InputError
from edm_sfm.images import scan_folder
from edm_sfm.matching import load_matcher, retrieval
from edm_sfm.matching.pairs import select_pairs, sequential_pairs
from edm_sfm.matching.sift import mutual_ratio_matches
from edm_sfm.sfm.pipeline import ReconstructOptions, match_into_database

ROOMS, PER_ROOM = 2, 6
VIEWS = ROOMS * PER_ROOM
CONFIG = SynthConfig(views=PER_ROOM, width=512, height=256, seed=5003, split="test", finish="mixed")


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """Two rendered scenes' panoramas in one folder, so that the pairs across them do not overlap at all:
    (folder, names, {(i, j): overlap} of the pairs that overlap, SIFT features)."""
    root = tmp_path_factory.mktemp("retrieval")
    folder = root / "images"
    folder.mkdir()
    overlaps = {}
    for room in range(ROOMS):
        render_scene(root, room, CONFIG, threads=2)
        names = [f"pano_{k:03d}.png" for k in range(PER_ROOM)]
        for k, name in enumerate(names):
            shutil.copy(root / f"scene_{room:04d}" / "images" / name, folder / f"{room}_{name}")
        index = {name: room * PER_ROOM + k for k, name in enumerate(names)}
        overlaps |= {(index[a], index[b]): o for a, b, o in read_pairs(root / f"scene_{room:04d}" / "pairs.txt")}
    names = [info.name for info in scan_folder(folder)]
    assert names == sorted(names) and len(names) == VIEWS
    matcher = load_matcher("sift")
    features = [matcher.features(cv2.cvtColor(cv2.imread(str(folder / n)), cv2.COLOR_BGR2RGB)) for n in names]
    return folder, names, overlaps, features


def _scores(features, method="vlad+votes"):
    return retrieval.similarity([retrieval.rank_descriptors(f) for f in features],
                                [retrieval.rank_descriptors(f, retrieval.VLAD_FEATURES) for f in features], method)


@pytest.mark.parametrize("method", retrieval.METHODS)
def test_overlapping_pairs_rank_above_those_that_do_not(scene, method):
    _, _, overlaps, features = scene
    scores = _scores(features, method)
    overlapping = [p for p, o in overlaps.items() if o >= 0.3]
    apart = [(i, j) for i in range(VIEWS) for j in range(i + 1, VIEWS) if i // PER_ROOM != j // PER_ROOM]
    assert len(overlapping) >= 12, overlapping  # the scene tests something
    # of every (overlapping, apart) couple, how often the overlapping pair scores higher
    ordered = np.mean([scores[a] > scores[b] for a in overlapping for b in apart])
    assert ordered >= 0.9, ordered
    pairs = set(select_pairs(VIEWS, "retrieval", top_k=PER_ROOM - 1, scores=scores))
    recall = len(pairs & set(overlapping)) / len(overlapping)
    assert recall >= 0.9, (recall, sorted(set(overlapping) - pairs))


def test_a_turned_copy_ranks_first(scene):
    folder, names, _, features = scene
    turn = sphere.rotation_about_y(np.radians(137.0))  # about the vertical: a sideways shift of the ERP image
    rgb = cv2.cvtColor(cv2.imread(str(folder / names[5])), cv2.COLOR_BGR2RGB)
    turned = load_matcher("sift").features(sphere.rotate_erp(rgb, turn))
    others = [retrieval.rank_descriptors(f) for f in features]
    # localize's ranking of map panoramas for a query
    assert retrieval.vote_ranking(retrieval.rank_descriptors(turned), others, 3)[0] == 5
    scores = _scores([*features, turned])
    assert int(np.argmax(scores[VIEWS])) == 5, scores[VIEWS]


def test_batched_votes_are_the_pairwise_mutual_nearest_neighbours(scene):
    _, _, _, features = scene
    sets = [retrieval.rank_descriptors(f) for f in features]
    sets[3] = sets[3][:1]  # one descriptor: no votes
    sets.append(sets[5][:100])  # others of different sizes in one batch
    for query in (sets[0], sets[7], sets[-1]):
        pairwise = [len(mutual_ratio_matches(query, other, 1.0)[0]) for other in sets]
        assert retrieval.vote_counts(query, sets, batch=5).tolist() == pairwise


def test_retrieval_pairs_are_at_most_k_per_panorama(scene):
    _, _, _, features = scene
    scores = _scores(features)
    for k in (1, 3, 5):
        pairs = select_pairs(VIEWS, "retrieval", top_k=k, scores=scores)
        assert len(set(pairs)) == len(pairs) and all(i < j for i, j in pairs)
        assert k * VIEWS / 2 <= len(pairs) <= k * VIEWS, (k, len(pairs))
        assert {i for pair in pairs for i in pair} == set(range(VIEWS))  # every panorama has its k


def test_loops_add_pairs_beyond_the_window(scene):
    _, _, _, features = scene
    scores = _scores(features)
    window = sequential_pairs(VIEWS, 1)
    looped = sequential_pairs(VIEWS, 1, loops=2, scores=scores)
    beyond = set(looped) - set(window)
    assert set(window) <= set(looped) and beyond
    assert all(j - i > 1 for i, j in beyond) and len(beyond) <= 2 * VIEWS
    assert sequential_pairs(VIEWS, 1, loops=0, scores=scores) == window


def test_the_pipeline_matches_only_the_retrieved_pairs(scene, tmp_path):
    folder, _, _, _ = scene
    options = ReconstructOptions(matcher="sift", max_size=512, pairs="retrieval", top_k=2)
    counts = match_into_database(scan_folder(folder), tmp_path / "database.db", options, progress=False)
    assert VIEWS <= counts["selected"] <= 2 * VIEWS and counts["matched"] == counts["selected"]
    assert counts["retrieval_seconds"] > 0 and counts["ok"] >= VIEWS - ROOMS, counts


@pytest.mark.parametrize("flags, message", [
    (["--pairs", "retrieval", "--top-k", "0"], "--top-k 0: must be at least 1"),
    (["--top-k", "3"], "--top-k 3: only with --pairs retrieval"),
    (["--pairs", "sequential", "--loops", "-1"], "--loops -1: must be at least 0"),
    (["--pairs", "retrieval", "--loops", "2"], "--loops 2: only with --pairs sequential"),
])
def test_bad_values_are_one_line_errors(scene, tmp_path, capsys, flags, message):
    folder, _, _, _ = scene
    assert main(["reconstruct", str(folder), str(tmp_path / "out"), "-q", *flags]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "out").exists()


def test_bad_values_of_the_library():
    scores = np.zeros((3, 3))
    with pytest.raises(InputError, match="--top-k 0"):
        select_pairs(3, "retrieval", top_k=0, scores=scores)
    with pytest.raises(InputError, match="needs similarity scores"):
        select_pairs(3, "retrieval", top_k=2)
    with pytest.raises(InputError, match="--loops -1"):
        sequential_pairs(3, 1, loops=-1, scores=scores)
    with pytest.raises(InputError, match="retrieval method"):
        retrieval.similarity([np.eye(4, dtype=np.float32)] * 2, method="nearest")


def test_a_vocabulary_fits_the_descriptors_there_are():
    assert len(retrieval.Vlad.fit([np.eye(16, dtype=np.float32)] * 2, clusters=64).centres) == 4
    with pytest.raises(InputError, match="no panorama has a feature"):
        retrieval.Vlad.fit([np.zeros((0, 16), np.float32)])
