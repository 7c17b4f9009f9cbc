"""Matching on a Dask cluster (``reconstruct --dask`` / ``--workers``): the same database as a serial run, resume,
a worker killed mid-run, and one-line errors."""

import os
import signal
import sqlite3

import pytest

pytest.importorskip("distributed")

from conftest import small_sample_copy  # noqa: E402
from edm_sfm.cli import main  # noqa: E402
from edm_sfm.images import scan_folder  # noqa: E402
from edm_sfm.sfm import distributed as dist  # noqa: E402
from edm_sfm.sfm import pipeline  # noqa: E402
from edm_sfm.sfm.pipeline import ReconstructOptions, match_into_database  # noqa: E402


@pytest.fixture(scope="module")
def five(sample, tmp_path_factory):
    """Five panoramas of the sample at 512 wide (10 exhaustive pairs), in a folder of their own."""
    return small_sample_copy(sample, tmp_path_factory.mktemp("five"), 5)


@pytest.fixture(scope="module")
def cluster():
    """The local cluster of ``--workers 2`` (2 single-threaded worker processes): its scheduler's address and a
    client of it."""
    with dist.connect(None, 2) as client:
        yield client.scheduler.address, client


def tables(path) -> dict:
    """Every table of a SQLite database, every row, blobs as bytes."""
    with sqlite3.connect(path) as db:
        names = [row[0] for row in db.execute("SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name")]
        return {name: db.execute(f"SELECT * FROM {name} ORDER BY rowid").fetchall() for name in names}


def test_tasks_hold_as_many_pairs_as_take_about_the_task_time():
    assert dist.ClusterMatching.batch(None) == 1  # nothing back yet
    assert dist.ClusterMatching.batch(dist.TASK_SECONDS / 4) == 4
    assert dist.ClusterMatching.batch(2.0) == 1 and dist.ClusterMatching.batch(0.0) == dist.MAX_BATCH


@pytest.mark.parametrize("batch", [1, 3])
def test_the_database_is_the_serial_one_and_a_rerun_sends_only_the_missing_pairs(five, cluster, tmp_path, monkeypatch,
                                                                                 batch):
    """One pair a task, or 3 (the last task of a run holding fewer): the same database."""
    monkeypatch.setattr(dist.ClusterMatching, "batch", staticmethod(lambda seconds_per_pair: batch))
    infos = scan_folder(five)
    serial = {"matcher": "sift", "auto_mask": True}
    for pairs in ("sequential", "exhaustive"):  # 4 pairs, then the 6 others (a resumed run)
        options = ReconstructOptions(**serial, pairs=pairs, window=1)
        first = match_into_database(infos, tmp_path / "serial" / "database.db", options, progress=False)
        options.dask = cluster[0]
        again = match_into_database(infos, tmp_path / "dask" / "database.db", options, progress=False)
        assert first == again
    assert again["matched"] == 6 and again["features_extracted"] == 0  # from OUT/features, written by the driver
    assert tables(tmp_path / "serial" / "database.db") == tables(tmp_path / "dask" / "database.db")
    assert len(tables(tmp_path / "dask" / "database.db")["two_view_geometries"]) == 10
    for path in (tmp_path / "serial" / "features").rglob("*.npz"):
        assert path.read_bytes() == (tmp_path / "dask" / path.relative_to(tmp_path / "serial")).read_bytes()


def test_retrieval_ranks_from_the_features_the_workers_extracted(five, cluster, tmp_path):
    infos = scan_folder(five)
    options = ReconstructOptions(matcher="sift", pairs="retrieval", top_k=1)
    first = match_into_database(infos, tmp_path / "serial" / "database.db", options, progress=False)
    options.dask = cluster[0]
    again = match_into_database(infos, tmp_path / "dask" / "database.db", options, progress=False)
    assert again["features_extracted"] == 5 and first["matched"] == again["matched"] < 10
    assert tables(tmp_path / "serial" / "database.db") == tables(tmp_path / "dask" / "database.db")


def test_a_worker_killed_mid_run_loses_no_pair(five, cluster, tmp_path, monkeypatch):
    address, client = cluster
    infos = scan_folder(five)
    options = ReconstructOptions(matcher="sift")
    match_into_database(infos, tmp_path / "serial" / "database.db", options, progress=False)

    pids = list(client.run(os.getpid).values())
    written, store = [], pipeline._store

    def store_then_kill(*args):
        written.append(store(*args))
        if len(written) == 1:  # the first pair is in: kill a worker while the other 9 are out
            os.kill(pids[0], signal.SIGKILL)
        return written[-1]

    monkeypatch.setattr(pipeline, "_store", store_then_kill)
    options.dask = address
    counts = match_into_database(infos, tmp_path / "dask" / "database.db", options, progress=False)
    assert counts["matched"] == 10 and len(written) == 10
    assert pids[0] not in client.run(os.getpid).values()  # it did die (its nanny started a new one)
    assert tables(tmp_path / "serial" / "database.db") == tables(tmp_path / "dask" / "database.db")


def test_edm_on_the_cluster_is_the_serial_run_at_one_thread(five, cluster, tmp_path):
    """EDM's matches depend on torch's CPU thread count (the order of its sums), so the workers' (one thread each)
    equal a serial run's at one thread; the pairs' mask goes to the workers with them."""
    import torch

    folder = tmp_path / "two"
    folder.mkdir()
    for info in scan_folder(five)[:2]:
        (folder / info.name).write_bytes(info.path.read_bytes())
    infos = scan_folder(folder)
    options = ReconstructOptions(matcher="edm", mask_nadir=30.0, matcher_options={"device": "cpu"})
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        match_into_database(infos, tmp_path / "serial" / "database.db", options, progress=False)
    finally:
        torch.set_num_threads(threads)
    options.dask = cluster[0]
    counts = match_into_database(infos, tmp_path / "dask" / "database.db", options, progress=False)
    assert counts["matched"] == 1 and counts["ok"] + counts["pure_rotation"] == 1
    assert tables(tmp_path / "serial" / "database.db") == tables(tmp_path / "dask" / "database.db")


def test_a_panorama_a_worker_cannot_read_is_one_line(tmp_path):
    with pytest.raises(dist.InputError, match="same path on every worker"):
        dist._read(str(tmp_path / "missing.jpg"), 512)


@pytest.mark.parametrize("flags, message", [
    (["--dask", "tcp://127.0.0.1:9", "--workers", "2"], "give one"),
    (["--workers", "0"], "at least 1"),
    (["--dask", "tcp://127.0.0.1:9"], "cannot reach a Dask scheduler"),  # nothing listens on port 9
    (["--dask", "nonsense"], "cannot reach a Dask scheduler"),
])
def test_bad_cluster_flags_are_one_line_errors(five, tmp_path, capsys, monkeypatch, flags, message):
    monkeypatch.setattr(dist, "CONNECT_TIMEOUT_S", 0.5)
    assert main(["reconstruct", str(five), str(tmp_path / "out"), "--matcher", "sift", "-q", *flags]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "out" / "database.db").exists()


def test_without_dask_the_flags_say_how_to_install_it(five, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(__import__("sys").modules, "distributed", None)  # import distributed -> ImportError
    assert main(["reconstruct", str(five), str(tmp_path / "out"), "--workers", "2", "-q"]) == 2
    assert "pip install 'edm-sfm[dask]'" in capsys.readouterr().err


def test_the_benchmark_table_gives_the_speed_up_and_the_split():
    from edm_sfm.bench.dask_speed import format_table

    rows = [{"matcher": "sift", "workers": n, "pairs": 28, "pairs_per_s": rate, "seconds": 28 / rate,
             "load_average": 1.0, "split": split, "worker_cpu_s": cpu}
            for n, rate, split, cpu in ((0, 5.0, None, 0.0), (1, 4.0, 1.0, 6.3), (2, 7.2, 1.98, 7.0))]
    header, line, note = format_table(rows).splitlines()
    assert header.split()[-7:] == ["2w/1w", "2w", "split", "1w", "cores", "2w", "cores"]
    assert line.split() == ["sift", "28", "5.00", "4.00", "7.20", "1.80x", "1.98", "0.90", "1.80"]
    assert "load average" in note
