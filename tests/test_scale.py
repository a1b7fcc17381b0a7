"""fw run's splits and fw data simulate's episodes as independent tasks: in one process, in a local pool of worker
processes and on a Ray cluster of two nodes this test starts on this machine — the same figures, the same set; a
failed task retried once and then reported, a killed driver resumed, the shared feature cache written safely."""

from __future__ import annotations

import multiprocessing
import os
import secrets
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mlflow.tracking import MlflowClient

from conftest import ROOT, fw_subprocess
from fw.framework.executor import LocalPool, RayExecutor, make_executor
from fw.framework.runner import run
from fw.framework.studyfile import load_study

STUDY = ROOT / "studies" / "uci_lp1_gru.yaml"
TINY = ["protocol.seeds=4", "train.epochs=2", "train.threads=1", "train.progress=false", "tracking.plots=false"]


def tiny_study(*overrides: str):
    return load_study(STUDY, [*TINY, *overrides])


def figures(result) -> dict[str, float]:
    return {name: split.case["f1_weighted"] for name, split in result.per_split.items()}


@pytest.fixture(scope="module")
def ray_cluster(tmp_path_factory):
    """A Ray head and a second node, one CPU each, on this machine (with a token of their own)."""
    pytest.importorskip("ray", reason="Ray is not installed (pip install -e '.[ray]'; the test extra has it)")
    import ray
    from ray.cluster_utils import Cluster

    saved = os.environ.get("RAY_AUTH_TOKEN_PATH")
    if saved is None:
        token = tmp_path_factory.mktemp("ray") / "token"
        token.write_text(secrets.token_hex(32))
        os.environ["RAY_AUTH_TOKEN_PATH"] = str(token)
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    cluster.add_node(num_cpus=1)
    cluster.wait_for_nodes()
    yield cluster.address
    ray.shutdown()
    cluster.shutdown()
    if saved is None:
        os.environ.pop("RAY_AUTH_TOKEN_PATH", None)


@pytest.fixture(scope="module")
def one_process(tmp_path_factory):
    """The tiny study's per-split figures in fw's own process (the reference of every executor)."""
    where = tmp_path_factory.mktemp("serial")
    return figures(run(tiny_study(), tracking_uri=f"sqlite:///{where / 'mlflow.db'}", console=None))


def test_one_process_two_workers_and_a_ray_cluster_give_the_same_figures(one_process, pool, ray_cluster, tmp_path):
    import ray

    two = figures(run(tiny_study(), console=None, executor=pool))
    assert two == one_process
    executor = RayExecutor(ray_cluster, 1, {"FW_CACHE_DIR": os.environ["FW_CACHE_DIR"]})
    try:
        assert executor.slots == 2 and "2 node(s)" in executor.describe()
        on_ray = figures(
            run(tiny_study(), tracking_uri=f"sqlite:///{tmp_path / 'ray.db'}", console=None, executor=executor)
        )
        # the workers read and write the driver's cache folder (FW_CACHE_DIR goes with the tasks)
        assert executor.submit(os.environ.get, "FW_CACHE_DIR").result(timeout=60) == os.environ["FW_CACHE_DIR"]
    finally:
        ray.shutdown()
    assert on_ray == one_process
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'ray.db'}")
    runs = client.search_runs([client.get_experiment_by_name("uci-lp1-gru").experiment_id])
    assert sorted(r.info.run_name for r in runs if "fw.split" in r.data.tags) == ["seed0", "seed1", "seed2", "seed3"]
    assert all(r.info.status == "FINISHED" for r in runs)
    assert all(r.data.metrics.get("f1_weighted") is not None for r in runs if "fw.split" in r.data.tags)


def _crash(*args):
    raise RuntimeError("injected fault: this worker fails")


@pytest.fixture(scope="module")
def pool():
    """Two local worker processes, kept for the module's tests (a worker loads the study's data set once)."""
    with LocalPool(2, 1) as workers:
        yield workers


class Flaky(LocalPool):
    """The local pool, with the tasks of one split failing ``times`` times before they run: an executor is anything
    that gives futures, and a test may bring its own."""

    def __init__(self, pool: LocalPool, split: str, times: int):
        self.pool, self.split, self.left = pool, split, times
        self.slots, self.threads = pool.slots, pool.threads

    def submit(self, fn, *args):
        if len(args) > 2 and getattr(args[2], "name", None) == self.split and self.left:
            self.left -= 1
            return self.pool.submit(_crash, *args)
        return self.pool.submit(fn, *args)

    def close(self, kill=False):
        pass  # the module's pool outlives it


def test_a_failed_task_is_retried_once(one_process, pool):
    flaky = Flaky(pool, "seed2", times=1)
    result = run(tiny_study(), console=None, executor=flaky)
    assert figures(result) == one_process and flaky.left == 0


def test_a_task_that_fails_twice_is_a_failed_split_run_and_resume_runs_it_again(one_process, pool, tmp_path, capsys):
    from rich.console import Console

    result = run(tiny_study(), console=Console(width=200), executor=Flaky(pool, "seed1", times=2))
    assert sorted(result.per_split) == ["seed0", "seed2", "seed3"]
    out = " ".join(capsys.readouterr().out.split())
    assert "1 of 4 splits failed" in out and "injected fault" in out
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    exp = client.get_experiment_by_name("uci-lp1-gru")
    runs = {r.info.run_name: r for r in client.search_runs([exp.experiment_id])}
    assert runs["seed1"].info.status == "FAILED" and "injected fault" in runs["seed1"].data.tags["fw.error"]
    parent = next(r for r in runs.values() if r.data.tags.get("fw.kind") == "run")
    assert parent.info.status == "FAILED" and parent.data.tags["fw.failed"] == "seed1"
    again = run(tiny_study(), console=None, executor=pool, resume=True)
    assert sorted(again.resumed) == ["seed0", "seed2", "seed3"] and figures(again) == one_process


def _children_finished(db: Path) -> int:
    """Finished split runs in the store, read without MLflow (whose client would create or migrate the store the
    driver is creating)."""
    import sqlite3

    if not db.exists():
        return 0
    try:
        with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=1) as con:
            return con.execute(
                "select count(*) from runs join tags on tags.run_uuid = runs.run_uuid where "
                "tags.key = 'fw.split' and runs.status = 'FINISHED'"
            ).fetchone()[0]
    except sqlite3.Error:  # not created yet
        return 0


def test_a_killed_driver_resumes_without_redoing_its_finished_splits(tmp_path):
    args = [STUDY, "--workers", "2", *sum((["--set", o] for o in [*TINY, "protocol.seeds=4", "train.epochs=15"]), [])]
    exe = Path(sys.executable).with_name("fw")
    driver = subprocess.Popen(
        [str(exe), "run", *map(str, args)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        cwd=tmp_path,
        env=os.environ.copy(),
    )
    deadline = time.time() + 240
    while _children_finished(tmp_path / "mlflow.db") < 2 and driver.poll() is None and time.time() < deadline:
        time.sleep(0.3)
    assert driver.poll() is None, driver.stderr.read().decode() if driver.stderr else ""
    driver.send_signal(signal.SIGKILL)
    driver.wait(30)
    finished = _children_finished(tmp_path / "mlflow.db")
    assert 2 <= finished < 4
    time.sleep(1)
    assert _children_finished(tmp_path / "mlflow.db") == finished  # its workers died with it: nothing more logged
    resumed = fw_subprocess("run", *args, "--resume", cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr
    assert f"{finished} of 4 splits already finished" in " ".join(resumed.stdout.split())
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    exp = client.get_experiment_by_name("uci-lp1-gru")
    names = [
        r.info.run_name
        for r in client.search_runs([exp.experiment_id])
        if "fw.split" in r.data.tags and r.info.status == "FINISHED"
    ]
    assert sorted(names) == sorted(f"seed{i}" for i in range(4))  # each split once: none run twice


def test_a_worker_killed_mid_task_is_retried(one_process, pool, capsys):
    import threading
    from rich.console import Console

    deadline = time.time() + 60
    while len(workers := multiprocessing.active_children()) < 2 and time.time() < deadline:
        time.sleep(0.1)  # the module's pool starts its two workers at once
    assert len(workers) == 2
    killed = []

    def cpu_ticks(pid: int) -> int:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return int(fields[11]) + int(fields[12])  # utime + stime

    def kill_one():  # once the worker is busy (an idle one waits on its pipe and uses no CPU): inside a task
        deadline, before = time.time() + 60, cpu_ticks(workers[0].pid)
        while time.time() < deadline:
            time.sleep(0.5)
            now = cpu_ticks(workers[0].pid)
            if now - before > 20:
                break
            before = now
        os.kill(workers[0].pid, signal.SIGKILL)
        killed.append(workers[0].pid)

    longer = ("protocol.seeds=2", "train.epochs=60", "train.early_stopping.patience=0")
    killer = threading.Thread(target=kill_one)
    killer.start()
    result = run(tiny_study(*longer), console=Console(width=200), executor=pool)
    killer.join()
    out = " ".join(capsys.readouterr().out.split())
    assert killed and "the worker process died (killed by signal 9); running it once more" in out
    reference = run(tiny_study(*longer), console=None)
    assert figures(result) == figures(reference)


def _hammer(root: str, value: float, rounds: int) -> None:
    from fw.framework.cache import FeatureCache
    from fw.framework.contract import Features

    cache = FeatureCache(Path(root))
    for _ in range(rounds):
        cache.put("ab" + "0" * 62, Features(np.full((400, 64), value), np.arange(400.0), "sequence"))


def test_two_processes_writing_one_cache_entry_never_leave_it_damaged(tmp_path):
    from fw.framework.cache import FeatureCache

    context = multiprocessing.get_context("spawn")
    writers = [context.Process(target=_hammer, args=(str(tmp_path), v, 60)) for v in (1.0, 2.0)]
    for w in writers:
        w.start()
    cache, seen = FeatureCache(tmp_path), set()
    while any(w.is_alive() for w in writers):
        got = cache.get("ab" + "0" * 62)
        if got is not None:
            values = np.unique(got.values)
            assert len(values) == 1 and got.values.shape == (400, 64)  # a whole entry of one writer, never a mix
            seen.add(float(values[0]))
    for w in writers:
        w.join()
        assert w.exitcode == 0
    assert seen and seen <= {1.0, 2.0}
    assert not list((tmp_path / "features").rglob("*.tmp"))  # no temporary file left behind


def test_simulate_gives_the_same_set_with_workers_and_on_ray(tmp_path, ray_cluster):
    common = ["data", "simulate", "--episodes", "2", "--classes", "safe", "DIS", "--seed", "3", "--image-size", "16"]
    one = fw_subprocess(*common, "--out", tmp_path / "one")
    two = fw_subprocess(*common, "--out", tmp_path / "two", "--workers", "2")
    ray = fw_subprocess(*common, "--out", tmp_path / "ray", "--executor", f"ray:{ray_cluster}")
    for done in (one, two, ray):
        assert done.returncode == 0, done.stderr
    diff = subprocess.run(["diff", "-r", tmp_path / "one" / "episodes", tmp_path / "two" / "episodes"])
    assert diff.returncode == 0
    diff = subprocess.run(["diff", "-r", tmp_path / "one" / "episodes", tmp_path / "ray" / "episodes"])
    assert diff.returncode == 0


@pytest.mark.parametrize(
    "option, says",
    [
        (["--workers", "0"], "--workers 0: give a number of worker processes from 1"),
        (["--workers", "-3"], "--workers -3: give a number of worker processes from 1"),
        (["--workers", "abc"], "--workers abc: give a number of worker processes from 1"),
        (["--executor", "dask"], "--executor dask: unknown executor; choose local (--workers N) or ray"),
        (["--executor", "ray:127.0.0.1:9"], "--executor ray: no Ray cluster at 127.0.0.1:9"),
        (["--executor", "ray:nowhere"], "write the cluster's address as HOST:PORT"),
        (["--executor", "ray", "--workers", "2"], "leave --workers out"),
    ],
)
def test_a_bad_executor_option_is_one_line(fw, option, says):
    code, out, err = fw("run", STUDY, *option)
    assert code == 3 and "Traceback" not in err
    text = " ".join(err.split())
    assert says in text and len(err.strip().splitlines()) <= 3  # one message (wrapped at the console's width)


def test_ray_missing_is_one_line_saying_what_to_install(fw, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails as it does where Ray is not installed
    code, _, err = fw("run", STUDY, "--executor", "ray")
    assert code == 3 and "pip install 'fw[ray]'" in " ".join(err.split())


def test_threads_per_task_never_oversubscribe_the_cores(monkeypatch):
    from fw.framework import executor as executors

    monkeypatch.setattr(executors, "machine_cores", lambda: 4)
    notes: list[str] = []
    pool = make_executor(2, None, None, notes.append)  # the study fixes no threads: cores / workers
    assert (pool.slots, pool.threads) == (2, 2) and not notes
    pool.close()
    pool = make_executor(4, None, 2, notes.append)  # it fixes 2: two at once, and a note says so
    assert (pool.slots, pool.threads) == (2, 2) and "2 run(s) at once" in notes[0]
    pool.close()
    assert make_executor(8, None, 4, notes.append) is None  # one at a time: fw's own process
