"""--cluster: the multi-flight tools on a Dask cluster write what the local pool writes, byte for byte; a worker that
dies costs no result; workers running other code are refused. The cluster is a LocalCluster on loopback (two
worker processes, 127.0.0.1, no dashboard), started once for the file and stopped after it; the worker-kill test
is the file's last (the killed worker's restart is the fixture's teardown's to stop)."""
from __future__ import annotations

import os
import signal
from concurrent.futures import as_completed

import pytest

distributed = pytest.importorskip("distributed")

from tools.study import executor  # noqa: E402
from tools.study.experiment import _fly_one, flight_jobs, run_jobs, scheme_of  # noqa: E402


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  scheduler_port=0, dashboard_address=None) as c, distributed.Client(c) as client:
        yield c.scheduler_address, client


def _files(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def test_experiment_on_the_cluster_writes_the_local_pools_files(cluster, tmp_path, capsys):
    from tools.study.experiment import main

    args = ["--gains", "ecpd_paper", "--gains", "grnn_stable", "--experiments", "lemniscate", "--seeds", "3",
            "--duration", "12", "--no-figures"]
    # the local side in this process (no pool of processes to start: the suite's time); that where a job runs
    # changes nothing of its result is what this file tests
    assert main([*args, "--out", str(tmp_path / "local"), "--workers", "1"]) == 0
    local_table = capsys.readouterr().out
    assert main([*args, "--out", str(tmp_path / "cluster"), "--cluster", cluster[0]]) == 0
    cluster_table = capsys.readouterr().out
    local, remote = _files(tmp_path / "local"), _files(tmp_path / "cluster")
    assert set(local) == {"results.json", "results.csv"} and local == remote
    assert cluster_table.replace(str(tmp_path / "cluster"), "OUT") == local_table.replace(str(tmp_path / "local"), "OUT")


def test_a_sweep_on_the_cluster_flies_the_same_rows_and_prints_the_same_thresholds(cluster, tmp_path, capsys):
    from tools.study.sweep import main

    args = ["--schemes", "ecpd_paper", "--experiments", "circle", "--x", "mocap.latency_s=0,0.1",
            "--y", "mocap.loss=0,0.2", "--seeds", "1"]
    assert main([*args, "--out", str(tmp_path / "local"), "--workers", "1"]) == 0   # (no pool to start: cheaper)
    local_out = capsys.readouterr().out
    assert main([*args, "--out", str(tmp_path / "cluster"), "--cluster", cluster[0]]) == 0
    cluster_out = capsys.readouterr().out
    # the store is appended as flights finish: the same lines, in the order they happened to finish
    lines = [sorted((tmp_path / d / "results.jsonl").read_text().splitlines()) for d in ("local", "cluster")]
    assert len(lines[0]) == 4 and lines[0] == lines[1]
    assert cluster_out.replace(str(tmp_path / "cluster"), "OUT") == local_out.replace(str(tmp_path / "local"), "OUT")


def test_tune_rule_on_the_cluster_writes_the_same_gain_file(cluster, tmp_path):
    import re

    from tests.sitl_harness import ROOT
    from tools.study.tune_rule import main

    rule = (ROOT / "tools" / "study" / "tuning.toml").read_text()
    rule = re.sub(r"^draws = .*$", "draws = 1", rule, flags=re.M)
    rule = re.sub(r'^experiments = .*$', 'experiments = ["lemniscate"]', rule, flags=re.M)
    (tmp_path / "small.toml").write_text(rule)
    outs = {}
    for where, flags in (("local", ["--workers", "1"]), ("cluster", ["--cluster", cluster[0]])):
        assert main(["--rule", str(tmp_path / "small.toml"), "--schemes", "ecpd", "--budget", "1", "--refine", "1",
                     "--cache", str(tmp_path / f"{where}.jsonl"), "--out-dir", str(tmp_path / where), *flags]) == 0
        outs[where] = (tmp_path / where / "ecpd_rule.toml").read_text().replace(str(tmp_path / where), "OUT")
        outs[where + " cache"] = (tmp_path / f"{where}.jsonl").read_bytes()
    # the file names the command that made it: the same but for the executor's flag
    strip = re.compile(r" --(workers 1|cluster [^\s`]+)")
    assert strip.sub("", outs["local"]) == strip.sub("", outs["cluster"])
    assert outs["local cache"] == outs["cluster cache"]


def test_a_cluster_gets_its_jobs_in_chunks_and_gives_them_back_in_order(cluster):
    """run_map sends a cluster chunks of jobs (a task each costs the scheduler milliseconds), results in job order."""
    address, client = cluster
    pool = executor.ClusterPool(client.get_executor(), 2)
    tasks = []
    real_map = pool.map
    pool.map = lambda fn, items: (tasks.append(len(items)), real_map(fn, items))[1]
    jobs = list(range(-40, 41))   # 81 jobs on 2 workers: chunks of CLUSTER_CHUNK
    assert list(executor.run_map(pool, abs, jobs)) == [abs(j) for j in jobs]
    assert tasks == [-(-len(jobs) // executor.CLUSTER_CHUNK)]
    assert list(executor.run_map(pool, abs, jobs[:5])) == [abs(j) for j in jobs[:5]] and tasks[-1] == 5   # too few


def test_a_cluster_gives_back_every_result_as_chunks_finish(cluster):
    """run_as_finished (the sweep's: rows stored as they come) sends a cluster chunks too, and loses no job."""
    address, client = cluster
    pool = executor.ClusterPool(client.get_executor(), 2)
    submitted = []
    real_submit = pool.submit
    pool.submit = lambda fn, *args: (submitted.append(args), real_submit(fn, *args))[1]
    jobs = list(range(-40, 41))
    assert sorted(executor.run_as_finished(pool, abs, jobs)) == sorted(abs(j) for j in jobs)
    assert len(submitted) == -(-len(jobs) // executor.CLUSTER_CHUNK)


def test_workers_running_other_code_are_refused_by_name(cluster):
    address, client = cluster
    victim = sorted(client.scheduler_info()["workers"])[0]

    def other_code():
        executor.code_identity = lambda: {"version": "0.0.0", "digest": "0" * 64}

    def restore():
        import importlib

        importlib.reload(executor)

    client.run(other_code, workers=[victim])
    try:
        with pytest.raises(executor.ClusterMismatch, match=rf"1 of 2 workers run other code.*{victim}"):
            executor.check_cluster(client)
    finally:
        client.run(restore, workers=[victim])
    assert executor.check_cluster(client)["workers"] == 2


def test_a_worker_killed_mid_run_costs_no_result(cluster):
    address, client = cluster
    jobs = flight_jobs([scheme_of("ecpd_paper"), scheme_of("grnn_stable")], ["lemniscate"], "lab", range(8))
    expected = run_jobs(jobs, progress=False, workers=1)
    with executor.flight_pool(address) as pool:
        futures = [pool.submit(_fly_one, j) for j in jobs]
        next(as_completed(futures))           # the cluster is flying
        pids = client.run(os.getpid)
        os.kill(sorted(pids.values())[0], signal.SIGKILL)
        unfinished = sum(not f.done() for f in futures)
        rows = [f.result() for f in futures]  # the scheduler re-runs the dead worker's jobs elsewhere
    assert unfinished > 0, "every job had finished before the kill: the test killed nothing"
    assert rows == expected
