"""The benchmark's chunks as Ray tasks: ``drone-rad compare --ray``, on a local Ray or a cluster.

:func:`run_chunks_on_ray` runs each :class:`~agents.evaluation.episodes.Chunk` of
:func:`~agents.evaluation.episodes.plan_chunks` as one Ray task, which steps the chunk as one
batch with :func:`~agents.evaluation.episodes.run_chunk` and returns its records; the driver
merges them with :func:`~agents.evaluation.episodes.merge_records`. The records are those of the
local run (every field but the wall time), whatever the number of workers and the order in
which the chunks finish: each chunk is a plain function of its inputs, and the merge sorts.

- **Where**: ``address`` (``--ray-address``), else the ``RAY_ADDRESS`` variable, which
  ``ray.init`` reads itself; with neither, a local Ray of ``workers`` CPUs (default: every
  core), started for the run and shut down after it. A Ray this process is already connected
  to is used as it is and left running. On a cluster, ``workers`` caps the tasks in flight.
  Ray 2.60 turns token authentication on for the Ray it starts; nothing here turns it off. To
  reach a cluster with token authentication at an explicit address, the driver needs
  ``RAY_AUTH_MODE=token`` and the cluster's token (``RAY_AUTH_TOKEN``, ``RAY_AUTH_TOKEN_PATH``
  or the file ``~/.ray/auth_token``), as every node does. Every node needs this package
  installed, at the same version, for its workers import it.
- **One thread per task**: each task asks for one CPU and runs with ``OMP_NUM_THREADS``,
  ``MKL_NUM_THREADS``, ``OPENBLAS_NUM_THREADS`` and ``NUMBA_NUM_THREADS`` set to 1 (and
  ``torch.set_num_threads(1)`` when the policy brought torch in), so that N tasks on N cores
  do not fight over them.
- **Only the project's episodes**: a task's input is plain data (the chunk's fields: text,
  integers, and environment keywords that are YAML-like values), and a task flies only a
  built-in policy (:data:`~agents.evaluation.policies.BUILTIN_POLICIES`) in a DroneRad
  environment. A ``module:factory`` policy is refused before anything starts: a user's import
  path is not executed on the cluster's workers. (A ``checkpoint`` other than the shipped one
  is a folder that must exist at the same path on every node; its ``model.zip`` is
  stable-baselines3's format, which unpickles parts of itself: use only checkpoints you trust.)
- **Fault tolerance**: a task whose worker dies (a killed process, a lost node) is run again,
  up to ``max_retries`` times; an exception raised by the task itself (a bad chunk) is not
  retried but reported. Every planned episode comes back exactly once, which is checked.
- **Load balance**: the chunks are submitted costliest first (by policy, an estimate measured
  with ``benchmarks/bench_ray.py``); this changes nothing but the wall time.

Example (what ``drone-rad compare --ray --policies PD iLQR --conditions default`` does, less
the tables)::

    from agents.evaluation import load_protocol, plan_chunks
    from agents.evaluation.distributed import run_chunks_on_ray

    chunks = plan_chunks(load_protocol().select(["default"]), ["PD", "iLQR"])
    records = run_chunks_on_ray(chunks, workers=2)   # == run_chunks(chunks)
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Callable, Collection, Iterable, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import fields
from typing import Any

from agents.evaluation.episodes import Chunk, EpisodeRecord, merge_records, run_chunk
from agents.evaluation.policies import BUILTIN_POLICIES, resolve_policy

__all__ = ["INSTALL_HINT", "MAX_RETRIES", "POLICY_COST", "TASK_NAME", "THREAD_VARIABLES", "check_chunk",
           "check_ray_policies", "check_ray_workers", "chunk_from_data", "chunk_to_data", "import_ray", "run_chunk_task", "run_chunks_on_ray",
           "task_options"]

INSTALL_HINT = 'pip install "drone-rad[ray]"'
"""How to install what ``--ray`` needs."""

TASK_NAME = "run_chunk_task"
"""The tasks' name: a worker running one has the process title ``ray::run_chunk_task``."""

MAX_RETRIES = 3
"""Times a chunk whose worker died is run again before the run fails."""

THREAD_VARIABLES = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
                    "NUMBA_NUM_THREADS": "1"}
"""The environment of every task's worker: one thread for numpy's BLAS, numba and torch."""

POLICY_COST = {"Info": 29.6, "iLQR": 20.1, "Oracle": 11.7, "PPO": 7.0, "PD": 3.1}
"""Wall time per episode [ms] on one thread, told flight included, for the submission order only
(costliest chunks first): the means over the four tiers measured by ``benchmarks/bench_ray.py``."""

_PLAIN_SCALARS = (str, int, float, bool, type(None))
_ENV_IDS: tuple[str, ...] | None = None

Progress = Callable[[int], object]


def _env_ids() -> tuple[str, ...]:
    global _ENV_IDS
    if _ENV_IDS is None:
        from drone_rad_env import ENV_IDS

        _ENV_IDS = tuple(ENV_IDS)
    return _ENV_IDS


# -- what a task may run ----------------------------------------------------------------------

def check_ray_policies(specs: Iterable[str]) -> None:
    """Refuse any policy that is not built in: on Ray, a ``module:factory`` would import and run
    a user's code on every worker of the cluster.

    Raises:
        ValueError: naming the policy and the built-in ones.
    """
    for spec in specs:
        if not (isinstance(spec, str) and spec in BUILTIN_POLICIES):
            raise ValueError(f"policy {spec!r} cannot run on Ray: only the built-in policies {list(BUILTIN_POLICIES)} "
                             "run on Ray workers (a module:factory would execute your import path on every node); "
                             "run it without --ray")


def _check_plain(value: Any, where: str, depth: int = 0) -> None:
    """``value`` is YAML-like data: text, numbers, booleans, None, and lists and mappings of them."""
    if depth > 8:
        raise ValueError(f"{where}: nested too deeply")
    if type(value) in _PLAIN_SCALARS:  # exact types: no subclasses with behaviour of their own
        if type(value) is float and not math.isfinite(value):
            raise ValueError(f"{where}: {value!r} is not a finite number")
        return
    if type(value) in (list, tuple):
        for i, item in enumerate(value):
            _check_plain(item, f"{where}[{i}]", depth + 1)
        return
    if type(value) is dict:
        for key, item in value.items():
            if type(key) is not str:
                raise ValueError(f"{where}: the key {key!r} is not text")
            _check_plain(item, f"{where}.{key}", depth + 1)
        return
    raise ValueError(f"{where}: {type(value).__name__} {value!r} is not plain data (text, numbers, booleans, null, "
                     "lists and mappings): a Ray task takes environment keywords as a protocol file gives them")


def check_chunk(chunk: Chunk) -> Chunk:
    """``chunk`` if a Ray task may run it: a built-in policy, a DroneRad environment, plain data.

    Raises:
        ValueError: what is wrong, naming the field.
    """
    if not isinstance(chunk, Chunk):
        raise ValueError(f"a Ray task runs a Chunk, got {type(chunk).__name__}")
    check_ray_policies([chunk.policy])
    if type(chunk.condition) is not str:
        raise ValueError(f"Chunk.condition must be text, got {chunk.condition!r}")
    if chunk.env_id not in _env_ids():
        raise ValueError(f"Chunk.env_id {chunk.env_id!r} cannot run on Ray: one of {list(_env_ids())}")
    if type(chunk.told) is not bool:
        raise ValueError(f"Chunk.told must be true or false, got {chunk.told!r}")
    if chunk.checkpoint is not None and type(chunk.checkpoint) is not str:
        raise ValueError(f"Chunk.checkpoint must be a folder's path as text, got {chunk.checkpoint!r}")
    _check_plain(dict(chunk.env), f"condition {chunk.condition}: env")
    return chunk


def chunk_to_data(chunk: Chunk) -> dict[str, Any]:
    """The chunk as plain data, checked (:func:`check_chunk`): what a task receives."""
    check_chunk(chunk)
    data = {f.name: getattr(chunk, f.name) for f in fields(chunk)}
    data["env"] = dict(chunk.env)
    data["first_seed"], data["count"] = int(chunk.first_seed), int(chunk.count)
    return data


def chunk_from_data(data: Mapping[str, Any]) -> Chunk:
    """The chunk of :func:`chunk_to_data`, checked again where it runs.

    Raises:
        ValueError: anything but a chunk's fields as plain data, or a chunk a task may not run.
    """
    if type(data) is not dict:
        raise ValueError(f"a Ray task takes a chunk as a mapping of its fields, got {type(data).__name__}")
    names = [f.name for f in fields(Chunk)]
    unknown = [key for key in data if key not in names]
    if unknown:
        raise ValueError(f"unknown chunk fields {unknown}; a chunk has {names}")
    _check_plain(data, "chunk")
    try:
        chunk = Chunk(**data)
    except TypeError as e:  # a missing field
        raise ValueError(f"not a chunk: {e}") from None
    return check_chunk(chunk)


def _check_trace(trace: bool | Collection[int]) -> bool | list[int]:
    if type(trace) is bool:
        return trace
    seeds = sorted(trace)
    if any(type(s) is not int for s in seeds):
        raise ValueError(f"trace: True, False or a collection of seeds (integers), got {trace!r}")
    return seeds


# -- the task ---------------------------------------------------------------------------------

def _one_thread_for_torch() -> None:
    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() != 1:
        torch.set_num_threads(1)


def run_chunk_task(data: Mapping[str, Any], trace: bool | Collection[int] = False) -> list[EpisodeRecord]:
    """The body of a Ray task: the chunk of ``data`` (:func:`chunk_to_data`) checked and flown here.

    Also callable without Ray (it is a plain function); on a worker it runs as ``ray::run_chunk_task``.

    Raises:
        ValueError: a chunk a task may not run, or one that fails as :func:`run_chunk` fails.
    """
    chunk = chunk_from_data(data)
    trace = _check_trace(trace)
    factory = resolve_policy(chunk.policy, chunk.checkpoint)
    _one_thread_for_torch()

    def one_thread_factory(env):
        policy = factory(env)
        _one_thread_for_torch()  # the policy may have imported torch just now
        return policy

    return run_chunk(chunk, one_thread_factory, trace=trace)


# -- the driver -------------------------------------------------------------------------------

def import_ray():
    """The ``ray`` module.

    Raises:
        ValueError: Ray is not installed, saying how to install it.
    """
    try:
        import ray
    except ImportError:
        raise ValueError(f"--ray needs Ray, which is not installed: {INSTALL_HINT}") from None
    return ray


@contextmanager
def _connected(address: str | None, workers: int | None):
    """Ray connected for the run: the one already connected, the cluster at ``address`` (or
    ``RAY_ADDRESS``), or a local Ray of ``workers`` CPUs started here and shut down after."""
    ray = import_ray()
    if ray.is_initialized():
        yield ray
        return
    keywords: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
    if address is None and not os.environ.get("RAY_ADDRESS"):
        # "local": a new Ray for the run, even where a `ray start` cluster runs (ray.init would join it)
        keywords.update(address="local", num_cpus=workers or os.cpu_count() or 1)
    else:
        keywords["address"] = address  # None: ray.init reads RAY_ADDRESS itself
    try:
        ray.init(**keywords)
    except ConnectionError as e:
        hint = ("" if os.environ.get("RAY_AUTH_MODE") == "token" else
                "; a cluster with token authentication needs RAY_AUTH_MODE=token here too")
        raise ValueError(f"cannot connect to Ray at {address or os.environ.get('RAY_ADDRESS')}: {e} (is it running, "
                         "and is its token here, as RAY_AUTH_TOKEN or in ~/.ray/auth_token?" + hint + ")") from None
    try:
        yield ray
    finally:
        ray.shutdown()


def task_options(max_retries: int = MAX_RETRIES) -> dict[str, Any]:
    """The options of every chunk's task (``ray.remote(...).options(**task_options())``): one CPU,
    one thread, named :data:`TASK_NAME`, run again when its worker dies but not when it raises."""
    return {"name": TASK_NAME, "num_cpus": 1, "max_retries": max_retries, "retry_exceptions": False,
            "runtime_env": {"env_vars": dict(THREAD_VARIABLES)}}


def _key(record: EpisodeRecord) -> tuple:
    return record.condition, record.policy, record.scenario, record.seed


def _planned(chunk: Chunk) -> list[tuple]:
    scenario = chunk.env.get("scenario", "random")
    return [(chunk.condition, chunk.policy, scenario, seed) for seed in chunk.seeds]


def _cost(chunk: Chunk) -> float:
    return POLICY_COST.get(chunk.policy, 1.0) * chunk.count * (2 if chunk.told else 1)


def check_ray_workers(workers: int | None) -> None:
    """A ``ValueError`` unless ``workers`` (Ray's CPUs, or the most tasks in flight) is None or an integer >= 1."""
    if workers is not None and (type(workers) is not int or workers < 1):
        raise ValueError(f"ray workers must be an integer >= 1, got {workers!r}")


def run_chunks_on_ray(
    chunks: Sequence[Chunk],
    *,
    trace: bool | Collection[int] = False,
    address: str | None = None,
    workers: int | None = None,
    progress: Progress | None = None,
    on_chunk: Callable[[Chunk], object] | None = None,
    max_retries: int = MAX_RETRIES,
) -> list[EpisodeRecord]:
    """Every chunk as a Ray task, merged: the records of ``run_chunks(chunks)``, every field but the wall time.

    Args:
        chunks: what to fly (:func:`~agents.evaluation.episodes.plan_chunks`): built-in policies only.
        trace: as :func:`~agents.evaluation.episodes.run_chunk`'s (True, or the seeds to keep traces of).
        address: the Ray cluster (``"auto"``, ``"HOST:6379"``); None: ``RAY_ADDRESS``, else a local Ray.
        workers: the local Ray's CPUs (default: ``os.cpu_count()``); on a cluster, the most tasks in flight.
        progress: called with the number of flights (episodes, twice with ``told``) of each chunk that ends.
        on_chunk: called with each chunk as it ends.
        max_retries: times a chunk whose worker died is run again.

    Raises:
        ValueError: Ray is not installed, a chunk a task may not run (all before Ray starts), two
            chunks that overlap, a chunk that failed on its worker, or a cluster that cannot be reached.
        ray.exceptions.RayError: a chunk whose worker died more than ``max_retries`` times.
    """
    check_ray_workers(workers)
    if type(max_retries) is not int or max_retries < 0:
        raise ValueError(f"max_retries must be an integer >= 0, got {max_retries!r}")
    chunks = list(chunks)
    payloads = [chunk_to_data(chunk) for chunk in chunks]
    trace = _check_trace(trace)
    planned = [key for chunk in chunks for key in _planned(chunk)]
    if len(set(planned)) != len(planned):
        raise ValueError("the chunks overlap: an episode is planned twice")
    if not chunks:
        return []
    order = sorted(range(len(chunks)), key=lambda i: -_cost(chunks[i]))  # stable: ties keep the plan's order
    parts: list[list[EpisodeRecord] | None] = [None] * len(chunks)
    import_ray()  # before anything starts
    with _connected(address, workers) as ray:
        task = ray.remote(run_chunk_task).options(**task_options(max_retries))
        limit = workers or len(chunks)  # a Ray already running may have more CPUs than asked for
        waiting = list(order)
        pending: dict[Any, int] = {}
        try:
            while waiting or pending:
                while waiting and len(pending) < limit:
                    i = waiting.pop(0)
                    pending[task.remote(payloads[i], trace)] = i
                (ref,), _ = ray.wait(list(pending), num_returns=1)
                i = pending.pop(ref)
                parts[i] = _received(ray, ref, chunks[i])
                if on_chunk is not None:
                    on_chunk(chunks[i])
                if progress is not None:
                    progress(chunks[i].count * (2 if chunks[i].told else 1))
        finally:
            for ref in pending:  # an error: stop what still runs on a cluster that outlives this run
                try:
                    ray.cancel(ref, force=True)
                except Exception:  # noqa: BLE001 (already ended or unreachable: nothing left to stop)
                    pass
    records = merge_records(parts)  # raises on an episode twice
    if sorted(map(_key, records)) != sorted(planned):
        raise ValueError("the records returned are not the episodes planned, each once")
    return records


def _received(ray, ref, chunk: Chunk) -> list[EpisodeRecord]:
    """The records of one finished task, checked to be its chunk's episodes in seed order."""
    try:
        records = ray.get(ref)
    except ray.exceptions.RayTaskError as e:
        cause = getattr(e, "cause", None)
        if isinstance(cause, ValueError):
            raise ValueError(f"{chunk.condition}/{chunk.policy}, seeds {chunk.first_seed}-"
                             f"{chunk.first_seed + chunk.count - 1}: {cause}") from None
        raise
    if [_key(r) for r in records] != _planned(chunk):
        raise ValueError(f"the task of {chunk.condition}/{chunk.policy} from seed {chunk.first_seed} returned "
                         "other episodes than its chunk's")
    return list(records)
