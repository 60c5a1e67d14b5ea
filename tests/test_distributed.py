"""agents.evaluation.distributed: the benchmark's chunks as Ray tasks give the local run's records.

Skipped where Ray is not installed (``pip install "drone-rad[ray]"``). One Ray of two CPUs is
shared by the module's tests (a start costs seconds); the first test starts and stops its own,
through the command line.
"""

import csv
import dataclasses
import io
import json
import os
import signal
import sys
import threading
import time

import pytest

ray = pytest.importorskip("ray")
import psutil  # noqa: E402  (ray vendors it and puts it on the path when imported)

from agents.cli import main  # noqa: E402
from agents.evaluation import Chunk, load_protocol, plan_chunks, run_chunks  # noqa: E402
from agents.evaluation.compare import compare  # noqa: E402
from agents.evaluation.distributed import (TASK_NAME, THREAD_VARIABLES, check_chunk, chunk_from_data,  # noqa: E402
                                           chunk_to_data, import_ray, run_chunk_task, run_chunks_on_ray,
                                           task_options)

FIRST = 1_000_000


def _suite(conditions=("default", "weak"), policies=("PD", "iLQR"), episodes=6, chunk_size=3, seed=FIRST):
    protocol = load_protocol().select(list(conditions), episodes=episodes, first_seed=seed)
    return plan_chunks(dataclasses.replace(protocol, chunk_size=chunk_size), list(policies))


def _keys(records):
    return [(r.condition, r.policy, r.scenario, r.seed) for r in records]


def _planned(chunks):
    return sorted((c.condition, c.policy, c.env.get("scenario", "random"), s) for c in chunks for s in c.seeds)


def _without(text: str, column: str) -> list[dict]:
    return [{k: v for k, v in row.items() if k != column} for row in csv.DictReader(io.StringIO(text))]


# -- the command line, on a Ray it starts and stops itself (before the shared one exists) ---------

def test_compare_on_ray_writes_the_files_of_the_local_run(tmp_path):
    assert not ray.is_initialized()
    arguments = ["compare", "--conditions", "paper", "weak", "--episodes", "4", "--policies", "PD", "Oracle",
                 "--no-progress", "--no-gif"]
    assert main([*arguments, "--output", str(tmp_path / "local")]) == 0
    assert main([*arguments, "--output", str(tmp_path / "ray"), "--ray", "--ray-workers", "2"]) == 0
    assert not ray.is_initialized()  # the Ray it started is shut down
    local, remote = tmp_path / "local", tmp_path / "ray"
    assert sorted(p.name for p in local.iterdir()) == sorted(p.name for p in remote.iterdir())
    episodes = _without((local / "episodes.csv").read_text(), "wall_time_s")
    assert len(episodes) == 2 * (2 + 4) and episodes == _without((remote / "episodes.csv").read_text(), "wall_time_s")
    assert _without((local / "summary.csv").read_text(), "wall_ms") == _without((remote / "summary.csv").read_text(), "wall_ms")

    def tables(path):  # the Markdown tables less their last column, the wall time
        return [line.rsplit("|", 2)[0] if line.startswith("|") else line for line in path.read_text().splitlines()]

    assert tables(local / "summary.md") == tables(remote / "summary.md")
    strip = [{k: v for k, v in e.items() if k != "wall_time_s"} for e in
             json.loads((local / "results.json").read_text())["episodes"]]
    assert strip == [{k: v for k, v in e.items() if k != "wall_time_s"} for e in
                     json.loads((remote / "results.json").read_text())["episodes"]]


# -- refused before anything starts -------------------------------------------------------------

def test_a_users_module_factory_is_refused_on_ray(tmp_path, capsys):
    with pytest.raises(ValueError, match=r"'test_evaluation:Hover' cannot run on Ray"):
        compare(["weak"], ["PD"], ["test_evaluation:Hover"], episodes=1, output=tmp_path, ray=True, progress=False,
                echo=False)
    code = main(["compare", "--conditions", "weak", "--policies", "PD", "--policy", "os:system", "--ray",
                 "--output", str(tmp_path), "--no-progress"])
    error = capsys.readouterr().err
    assert code == 2 and "'os:system' cannot run on Ray" in error and error.count("\n") == 1
    assert not ray.is_initialized() and not list(tmp_path.iterdir())  # nothing ran, nothing was written
    with pytest.raises(ValueError, match="needs ray=True"):
        compare(["weak"], ["PD"], episodes=1, output=tmp_path, ray_workers=2, progress=False, echo=False)


def test_a_task_runs_only_a_built_in_policy_in_a_dronerad_env_on_plain_data():
    good = chunk_to_data(Chunk("weak", {"tier": "weak", "attenuation": [0.5, 2.0]}, "PD", FIRST, 2))
    assert chunk_from_data(good) == Chunk("weak", {"tier": "weak", "attenuation": [0.5, 2.0]}, "PD", FIRST, 2)
    for change, message in [
        ({"policy": "os:system"}, "cannot run on Ray"),
        ({"policy": "builtins:eval"}, "cannot run on Ray"),
        ({"env_id": "CartPole-v1"}, "env_id"),
        ({"env": {"attenuation": object()}}, "not plain data"),
        ({"env": {"attenuation": float("nan")}}, "not a finite number"),
        ({"env": {"tier": "weak", 3: 1}}, "not text"),
        ({"env": {"arena": [0.0, {"x": (1, b"bytes")}]}}, "not plain data"),
        ({"checkpoint": 7}, "checkpoint"),
        ({"told": 1}, "told"),
        ({"shell": "rm -rf /"}, "unknown chunk fields"),
    ]:
        with pytest.raises(ValueError, match=message):
            run_chunk_task({**good, **change})  # checked inside the task itself
    with pytest.raises(ValueError, match="mapping of its fields"):
        chunk_from_data(Chunk("weak", {}, "PD", FIRST, 1))  # the dataclass itself is not what a task takes
    import numpy as np

    with pytest.raises(ValueError, match="not plain data"):  # a numpy scalar is an object of its own
        check_chunk(Chunk("attenuating", {"attenuation": np.float64(1.0)}, "PD", FIRST, 1))
    with pytest.raises(ValueError, match="not plain data"):  # refused by the driver before Ray starts
        run_chunks_on_ray([Chunk("c", {"attenuation": {1.0, 2.0}}, "PD", FIRST, 1)])
    with pytest.raises(ValueError, match="planned twice"):
        run_chunks_on_ray([Chunk("c", {}, "PD", FIRST, 3), Chunk("c", {}, "PD", FIRST + 2, 3)])
    assert not ray.is_initialized()


def test_without_ray_the_error_says_what_to_install(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails
    with pytest.raises(ValueError, match=r'pip install "drone-rad\[ray\]"'):
        import_ray()
    with pytest.raises(ValueError, match=r'pip install "drone-rad\[ray\]"'):
        compare(["weak"], ["PD"], episodes=1, output=tmp_path, ray=True, progress=False, echo=False)


# -- on one shared local Ray of two CPUs ---------------------------------------------------------

@pytest.fixture(scope="module")
def shared_ray():
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def suite():
    chunks = _suite()
    return chunks, run_chunks(chunks, trace=[FIRST, FIRST + 4])


@pytest.mark.parametrize("workers", [1, 2])
def test_ray_records_equal_the_local_run_episode_for_episode(shared_ray, suite, workers):
    chunks, local = suite
    assert len(chunks) == 8 and len(local) == 24
    ended, flights = [], []
    records = run_chunks_on_ray(chunks, trace=[FIRST, FIRST + 4], workers=workers, progress=flights.append,
                                on_chunk=ended.append)
    assert ray.is_initialized()  # a Ray it did not start is left running
    assert records == local and _keys(records) == _keys(local) and _keys(records) == _planned(chunks)
    assert sorted(ended, key=chunks.index) == chunks and sum(flights) == 2 * 24  # told: two flights per episode
    if workers == 1:  # one at a time, the costliest first: iLQR before PD
        assert [c.policy for c in ended] == ["iLQR"] * 4 + ["PD"] * 4
    for mine, theirs in zip(records, local):
        assert (mine.trace is None) == (theirs.trace is None) == (mine.seed not in (FIRST, FIRST + 4))
        if mine.trace is not None:
            assert (mine.trace.states == theirs.trace.states).all()


def test_each_task_runs_on_one_thread(shared_ray):
    def threads():
        import numba
        import torch

        return ({name: os.environ.get(name) for name in THREAD_VARIABLES}, numba.config.NUMBA_NUM_THREADS,
                torch.get_num_threads())

    options = task_options()
    assert options["num_cpus"] == 1 and options["max_retries"] >= 1 and options["retry_exceptions"] is False
    variables, numba_threads, torch_threads = ray.get(ray.remote(threads).options(**options).remote())
    assert variables == THREAD_VARIABLES and numba_threads == 1 and torch_threads == 1


def test_an_error_in_a_task_is_reported_not_retried(shared_ray):
    with pytest.raises(ValueError, match=r"weak/PD, seeds 1000000-1000001: .*tier"):
        run_chunks_on_ray([Chunk("weak", {"tier": "hard"}, "PD", FIRST, 2)])


def test_a_chunk_whose_worker_is_killed_is_run_again_and_no_episode_is_lost_or_doubled(shared_ray):
    chunks = _suite(policies=("iLQR", "Info"), episodes=12, chunk_size=4, seed=FIRST + 100)
    local = run_chunks(chunks)
    killed: list[int] = []
    stop = threading.Event()

    def kill_a_running_task():
        while not stop.is_set() and not killed:
            for process in psutil.process_iter(["pid", "cmdline"]):
                title = " ".join(process.info["cmdline"] or ())
                if title.startswith(f"ray::{TASK_NAME}") and process.pid != os.getpid():
                    try:
                        os.kill(process.pid, signal.SIGKILL)
                    except ProcessLookupError:
                        continue  # ended meanwhile: catch another one
                    killed.append(process.pid)
                    break
            time.sleep(0.002)

    killer = threading.Thread(target=kill_a_running_task, daemon=True)
    killer.start()
    try:
        records = run_chunks_on_ray(chunks, workers=2)
    finally:
        stop.set()
        killer.join(10)
    assert killed, "no chunk was caught running: nothing was killed"
    assert not psutil.pid_exists(killed[0]) or psutil.Process(killed[0]).status() == psutil.STATUS_ZOMBIE
    assert _keys(records) == _planned(chunks) and records == local
