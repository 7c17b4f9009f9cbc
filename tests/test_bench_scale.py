"""``bench scale``: stage spans laid out from a report, per-stage memory peaks, growth exponents, and one real
run on the bundled sample."""

import pytest

from edm_sfm.bench.scale import growth, stage_spans, stage_table


def _report() -> dict:
    return {"timings_s": {"load_images": 1.0, "matching": 4.0, "mapping": 3.0},
            "pairs": {"retrieval_seconds": 1.5},
            "mapper": {"timings_s": {"rotations": 1.0, "bundle_adjustment": 2.0}}}


def test_stage_spans_follow_the_report_end_to_end():
    spans = stage_spans(_report(), start=10.0)
    assert spans == [("load_images", 10.0, 11.0), ("retrieval", 11.0, 12.5), ("matching", 12.5, 15.0),
                     ("rotations", 15.0, 16.0), ("bundle_adjustment", 16.0, 18.0)]


def test_stage_table_takes_each_stage_peak_above_the_baseline():
    mb = 2**20
    samples = [(10.5, 110 * mb), (12.0, 300 * mb), (14.0, 150 * mb), (17.0, 180 * mb)]
    table = stage_table(stage_spans(_report(), 10.0), samples, baseline=100 * mb)
    assert table["load_images"] == {"seconds": 1.0, "peak_mb": 10.0}
    assert table["retrieval"]["peak_mb"] == 200.0 and table["matching"]["peak_mb"] == 50.0
    assert table["rotations"]["peak_mb"] is None  # no sample fell inside it
    assert table["bundle_adjustment"] == {"seconds": 2.0, "peak_mb": 80.0}


def test_growth_is_the_exponent_in_the_number_of_pairs():
    rows = [{"pairs": p, "stages": {"linear": {"seconds": 0.01 * p, "peak_mb": 5.0},
                                    "square": {"seconds": 1e-4 * p * p, "peak_mb": 0.1 * p},
                                    "tiny": {"seconds": 0.001, "peak_mb": 1.0}}} for p in (100, 200, 400)]
    seconds, memory = growth(rows), growth(rows, "peak_mb")
    assert seconds["linear"] == pytest.approx(1.0) and seconds["square"] == pytest.approx(2.0)
    assert seconds["tiny"] is None  # below MIN_SECONDS everywhere: no fit
    assert memory["linear"] == pytest.approx(0.0) and memory["square"] == pytest.approx(1.0)


def test_scale_bench_runs_reconstruct_per_size_in_a_fresh_process(sample, tmp_path):
    """Two sizes of the sample (SIFT at 512 wide, retrieval pairs): each row has its pairs, the panoramas placed
    right against the truth, every stage's time and memory; a size beyond the scene is a one-line error."""
    from edm_sfm.bench.scale import benchmark, format_table
    from edm_sfm.errors import InputError

    result = benchmark(sample["out_dir"], [4, 6], tmp_path / "work", matcher="sift", top_k=3, max_size=512,
                       threads=1, progress=False)
    small, large = result["rows"]
    assert (small["panoramas"], large["panoramas"]) == (4, 6)
    assert 0 < small["pairs"] <= large["pairs"] <= 15
    assert 0 <= large["right"] <= large["registered"] <= 6 and large["right"] >= 3
    for row in result["rows"]:
        assert {"retrieval", "matching", "rotations", "bundle_adjustment"} <= set(row["stages"])
        assert row["peak_rss_mb"] > row["baseline_mb"] > 0 and row["total_s"] > 0
    assert "bundle_adjustment" in format_table(result)
    with pytest.raises(InputError, match="has 10 panoramas"):
        benchmark(sample["out_dir"], [4, 11], tmp_path / "work", matcher="sift", progress=False)


def test_a_panorama_reconstruct_cannot_read_is_one_line(sample, tmp_path):
    """A panorama that reconstruct would refuse is one line before any run starts."""
    import shutil

    from edm_sfm.bench.scale import benchmark
    from edm_sfm.errors import InputError

    scene = tmp_path / "scene"
    shutil.copytree(sample["out_dir"] / "images", scene / "images")
    shutil.copy(sample["out_dir"] / "poses.json", scene / "poses.json")
    first = sorted((scene / "images").iterdir())[0]
    first.write_bytes(b"not an image")
    with pytest.raises(InputError, match=r"pano_000\.jpg: "):
        benchmark(scene, [2], tmp_path / "work", matcher="sift", progress=False)
