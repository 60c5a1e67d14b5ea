"""Tables that rank: success with Wilson intervals, search overhead with paired bootstrap intervals.

Every policy flies the same scenes (the same seeds), so the honest comparison of two policies'
times is *paired*: on the episodes both capture, the ratio of their median times, with a
bootstrap interval that resamples those shared episodes (the same resample for both, seeded).
The *search overhead* is that ratio against the oracle (the iLQR expert told the true source):
1.0 is a searcher that loses no time to not knowing where the source is.

:func:`summarise` turns records into one :class:`Summary` per condition and policy,
:func:`paired_time_ratio` compares any two policies, :func:`format_table` writes a condition's
Markdown table and :func:`write_results` the CSV and JSON files with the metadata of the run.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import platform
import subprocess
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import norm

from agents.evaluation.episodes import EpisodeRecord
from agents.files import check_output_folder
from agents.evaluation.protocol import Protocol

__all__ = ["PairedRatio", "Summary", "format_comparisons", "format_table", "git_commit", "paired_time_ratio",
           "pairwise_ratios", "run_metadata", "summarise", "wilson_interval", "write_results"]

CONFIDENCE = 0.95
"""The level of every interval in the tables."""

MIN_BOOTSTRAP_PAIRS = 10
"""The fewest shared episodes a paired ratio is given a bootstrap interval for: below that the
resamples' medians take a handful of values and the percentiles are the sample's own extremes
(two episodes give three values, the "interval" the range of their two ratios), not an interval
of ``CONFIDENCE``."""


def wilson_interval(successes: int, trials: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion ``successes / trials``.

    Unlike the normal approximation it stays inside [0, 1] and keeps its coverage at rates near
    0 or 1, where a benchmark's success rates live (Newcombe 1998, method 3).

    Raises:
        ValueError: ``trials < 1`` or ``successes`` outside ``0..trials``.
    """
    counts = all(isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) for v in (successes, trials))
    if not counts or trials < 1 or not 0 <= successes <= trials:
        raise ValueError(f"need whole numbers 0 <= successes <= trials and trials >= 1, got {successes!r} of {trials!r}")
    z = float(norm.ppf(0.5 + confidence / 2))
    p = successes / trials
    z2n = z * z / trials
    center = (p + z2n / 2) / (1 + z2n)
    half = z / (1 + z2n) * math.sqrt(p * (1 - p) / trials + z2n / (4 * trials))
    # (at 0 and at n successes a bound is 0 or 1 exactly; computed, it rounds to 1e-17 inside,
    # and the point then lies outside its own interval)
    low = 0.0 if successes == 0 else max(0.0, center - half)
    high = 1.0 if successes == trials else min(1.0, center + half)
    return low, high


@dataclass(frozen=True)
class PairedRatio:
    """``policy``'s median time to capture over ``reference``'s on the episodes both capture.

    Attributes:
        condition, policy, reference: what is compared.
        shared: the number of episodes both capture.
        ratio: the median time of ``policy`` over that of ``reference`` (NaN without shared episodes).
        low, high: the paired bootstrap interval of the ratio (NaN with fewer than :data:`MIN_BOOTSTRAP_PAIRS` shared).
    """

    condition: str
    policy: str
    reference: str
    shared: int
    ratio: float
    low: float
    high: float


def paired_time_ratio(
    records: Iterable[EpisodeRecord],
    condition: str,
    policy: str,
    reference: str,
    *,
    resamples: int = 2000,
    seed: int = 0,
    confidence: float = CONFIDENCE,
) -> PairedRatio:
    """The paired ratio of median times to capture of ``policy`` over ``reference`` in ``condition``.

    The interval is the percentile bootstrap: ``resamples`` draws with replacement of the
    shared episodes (each draw the same episodes for both policies), the ratio of medians of
    each, and the central ``confidence`` of those ratios. The same ``seed`` gives the same
    interval. Fewer than :data:`MIN_BOOTSTRAP_PAIRS` shared episodes get the ratio without one.
    """
    captured: dict[tuple[str, str, int], dict[str, float]] = {}
    for r in records:
        if r.condition == condition and r.success and r.policy in (policy, reference):
            captured.setdefault((r.condition, r.scenario, r.seed), {})[r.policy] = r.time_s
    pairs = np.array([(t[policy], t[reference]) for t in captured.values() if policy in t and reference in t]).reshape(-1, 2)
    shared = len(pairs)
    nan = float("nan")
    if shared == 0:
        return PairedRatio(condition, policy, reference, 0, nan, nan, nan)
    ratio = float(np.median(pairs[:, 0]) / np.median(pairs[:, 1]))
    if shared < MIN_BOOTSTRAP_PAIRS:
        return PairedRatio(condition, policy, reference, shared, ratio, nan, nan)
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, shared, size=(resamples, shared))
    ratios = np.median(pairs[draws, 0], axis=1) / np.median(pairs[draws, 1], axis=1)
    tail = (1 - confidence) / 2
    low, high = np.quantile(ratios, [tail, 1 - tail])
    return PairedRatio(condition, policy, reference, shared, ratio, float(low), float(high))


@dataclass(frozen=True)
class Summary:
    """One condition and policy in numbers (a table row).

    Times, paths and efforts are medians over the captured episodes; the final error is the
    median over all episodes; rates are fractions of the episodes.
    """

    condition: str
    policy: str
    episodes: int
    success_rate: float
    success_low: float
    success_high: float
    collision_rate: float
    out_of_arena_rate: float
    timeout_rate: float
    median_time_s: float
    median_path_m: float
    median_effort: float
    told_success_rate: float
    median_told_time_s: float
    final_error_m: float
    wall_ms: float
    overhead: float
    overhead_low: float
    overhead_high: float
    overhead_shared: int


def summarise(
    records: Sequence[EpisodeRecord],
    *,
    reference: str | None = "Oracle",
    resamples: int = 2000,
    seed: int = 0,
    told: bool = True,
) -> list[Summary]:
    """One :class:`Summary` per (condition, policy), in the order they first appear in ``records``.

    Args:
        records: the episodes (of any number of conditions and policies).
        reference: the policy the overhead is measured against; None or a policy not in the
            records leaves the overhead NaN.
        resamples, seed: the paired bootstrap.
        told: the records carry told-the-source times (else those columns are NaN).
    """
    groups: dict[tuple[str, str], list[EpisodeRecord]] = {}
    for r in records:
        groups.setdefault((r.condition, r.policy), []).append(r)
    out = []
    for (condition, policy), group in groups.items():
        n = len(group)
        captured = [r for r in group if r.success]
        told_times = [r.told_time_s for r in group if not math.isnan(r.told_time_s)]
        low, high = wilson_interval(len(captured), n)
        nan = float("nan")
        if reference is None or (condition, reference) not in groups:
            overhead = PairedRatio(condition, policy, str(reference), 0, nan, nan, nan)
        elif policy == reference:  # 1 by definition, no interval to show
            overhead = PairedRatio(condition, policy, reference, len(captured), 1.0 if captured else nan, nan, nan)
        else:
            overhead = paired_time_ratio(records, condition, policy, reference, resamples=resamples, seed=seed)
        out.append(Summary(
            condition=condition, policy=policy, episodes=n, success_rate=len(captured) / n, success_low=low,
            success_high=high, collision_rate=_rate(group, "collision"), out_of_arena_rate=_rate(group, "out_of_arena"),
            timeout_rate=_rate(group, "time_limit"), median_time_s=_median(r.time_s for r in captured),
            median_path_m=_median(r.path_length_m for r in captured), median_effort=_median(r.control_effort for r in captured),
            told_success_rate=len(told_times) / n if told else float("nan"), median_told_time_s=_median(told_times),
            final_error_m=_median(r.final_error_m for r in group), wall_ms=1e3 * float(np.mean([r.wall_time_s for r in group])),
            overhead=overhead.ratio, overhead_low=overhead.low, overhead_high=overhead.high, overhead_shared=overhead.shared,
        ))
    return out


def pairwise_ratios(records: Sequence[EpisodeRecord], conditions: Sequence[str], policies: Sequence[str], *,
                    resamples: int = 2000, seed: int = 0) -> list[PairedRatio]:
    """The paired time ratio of every pair of ``policies`` (each later one over each earlier one) per condition."""
    present = {(r.condition, r.policy) for r in records}
    out = []
    for condition in conditions:
        names = [p for p in policies if (condition, p) in present]
        for i, reference in enumerate(names):
            for policy in names[i + 1:]:
                out.append(paired_time_ratio(records, condition, policy, reference, resamples=resamples, seed=seed))
    return out


def _rate(group: Sequence[EpisodeRecord], cause: str) -> float:
    return sum(r.cause == cause for r in group) / len(group)


def _median(values: Iterable[float]) -> float:
    values = list(values)
    return float(np.median(values)) if values else float("nan")


def _number(value: float, fmt: str) -> str:
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) else fmt.format(value)


def _with_interval(text: str, low: float, high: float, fmt: str) -> str:
    return text if math.isnan(low) else f"{text} [{fmt.format(low)}, {fmt.format(high)}]"


def _percent(rate: float, low: float = math.nan, high: float = math.nan) -> str:
    """``"99.5%"``, or ``"99.5% [97.2, 99.9]"`` with an interval."""
    return "-" if math.isnan(rate) else _with_interval(f"{100 * rate:.1f}%", 100 * low, 100 * high, "{:.1f}")


def _ratio(ratio: float, low: float = math.nan, high: float = math.nan) -> str:
    """``"2.41x"``, or ``"2.41x [2.30, 2.55]"`` with an interval."""
    return "-" if math.isnan(ratio) else _with_interval(f"{ratio:.2f}x", low, high, "{:.2f}")


TABLE_COLUMNS = ("policy", "success [95 % CI]", "collisions", "out of arena", "timeouts", "time [s]", "told [s]",
                 "overhead [95 % CI]", "path [m]", "effort [s]", "final error [m]", "wall [ms/episode]")
"""The columns of :func:`format_table`."""


def _told(s: Summary) -> str:
    """The told time, and the told flights' capture rate where it is below 1 (a median over the
    captures alone would hide the others)."""
    time = _number(s.median_told_time_s, "{:.1f}")
    rate = s.told_success_rate
    return f"{time} ({100 * rate:.0f}% captured)" if isinstance(rate, float) and math.isfinite(rate) and rate < 1.0 else time


def format_table(summaries: Sequence[Summary], condition: str) -> str:
    """The Markdown table of one condition: a row per policy.

    ``success`` is the capture rate with its Wilson interval; ``time``, ``path`` and ``effort``
    medians over captures; ``told`` the median time to capture told the source (with the share
    of the told flights that captured, where some did not); ``overhead``
    the median time over the oracle's on the episodes both capture, with its paired bootstrap
    interval; ``final error`` the median distance of the last estimate from the source.
    """
    lines = ["| " + " | ".join(TABLE_COLUMNS) + " |", "|" + "|".join("---" for _ in TABLE_COLUMNS) + "|"]
    for s in (s for s in summaries if s.condition == condition):
        cells = [
            s.policy, _percent(s.success_rate, s.success_low, s.success_high), _percent(s.collision_rate),
            _percent(s.out_of_arena_rate), _percent(s.timeout_rate), _number(s.median_time_s, "{:.1f}"),
            _told(s), _ratio(s.overhead, s.overhead_low, s.overhead_high),
            _number(s.median_path_m, "{:.1f}"), _number(s.median_effort, "{:.2f}"), _number(s.final_error_m, "{:.2f}"),
            _number(s.wall_ms, "{:.0f}"),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def format_comparisons(ratios: Sequence[PairedRatio], condition: str) -> str:
    """A Markdown table of the paired time ratios of one condition ("" without any)."""
    rows = [r for r in ratios if r.condition == condition]
    if not rows:
        return ""
    lines = ["| policy / other | shared captures | median time ratio [95 % CI] |", "|---|---|---|"]
    for r in rows:
        lines.append(f"| {r.policy} / {r.reference} | {r.shared} | {_ratio(r.ratio, r.low, r.high)} |")
    return "\n".join(lines)


LIBRARIES = ("numpy", "numba", "gymnasium", "stable-baselines3", "torch", "scipy")
"""The libraries whose versions ``results.json`` records."""


def output_folder(output: str | Path) -> Path:
    """``output`` made as a folder (with its parents) for a command's files, or a ``ValueError``
    where it is a file (:func:`~agents.files.check_output_folder`): before anything runs, so that
    a run is not flown for nothing."""
    output = check_output_folder(output)
    output.mkdir(parents=True, exist_ok=True)
    return output


def run_metadata(protocol: Protocol | None = None, checkpoint: str | Path | None = None) -> dict[str, Any]:
    """What produced a result: the package version, the git commit (None outside a git
    checkout), the library versions, Python, the platform, the CPU and the SIMD kernels numpy
    dispatches to (Info's flights, and so the agent's, depend on them in the last bit), the time,
    the protocol, and the PPO row's checkpoint (its folder and the SHA-256 of its files; None
    where no PPO row ran)."""
    import drone_rad_env

    versions = {}
    for name in LIBRARIES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return {
        "package_version": drone_rad_env.__version__,
        "git_commit": git_commit(),
        "git_modified": git_modified(),
        "libraries": versions,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu": cpu_name(),
        "numpy_simd": numpy_simd(),
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "protocol": None if protocol is None else protocol.as_dict(),
        "protocol_file": None if protocol is None else protocol.source,
        "checkpoint": None if checkpoint is None else _checkpoint_record(Path(checkpoint)),
    }


def _checkpoint_record(folder: Path) -> dict[str, Any]:
    """A checkpoint (relative to the package's root where it lies inside it, the shipped one's
    the same on every machine; else absolute) and the SHA-256 of each of its files that decide
    the actions: every file the agent loads (:func:`~agents.agent.loaded_files`: the run's config
    with the action layer, and the model and the normaliser, or an RLlib run's ``rllib_module/``
    files), by its path in the run folder, sorted."""
    from agents.agent import loaded_files

    folder = folder.resolve()
    try:
        path = folder.relative_to(Path(__file__).resolve().parents[2]).as_posix()
    except ValueError:
        path = str(folder)
    # (a run folder, or one of its checkpoints' models)
    digests = {name: hashlib.sha256(file.read_bytes()).hexdigest() for name, file in loaded_files(folder).items()}
    return {"path": path, "sha256": digests}


def cpu_name() -> str | None:
    """The processor's model name (Linux's ``/proc/cpuinfo``; elsewhere ``platform.processor()``), or None."""
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            for line in cpuinfo:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or None


def numpy_simd() -> list[str] | None:
    """The SIMD feature groups numpy dispatches its kernels to on this machine (e.g. ``X86_V3``
    for AVX2), as ``numpy.show_runtime()`` reports them, or None where numpy does not say."""
    try:  # (numpy exposes the table only privately; show_runtime prints it)
        from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    except ImportError:
        return None
    return [name for name in __cpu_dispatch__ if __cpu_features__.get(name)]


def git_commit() -> str | None:
    """The commit of the checkout the code runs from, or None (an installed copy, no git)."""
    output = _git("rev-parse", "HEAD")
    return output.strip() or None if output is not None else None


def git_modified() -> list[str] | None:
    """The tracked files of that checkout that differ from its commit (a run on uncommitted code
    says so), or None where :func:`git_commit` is None."""
    output = _git("status", "--porcelain", "--untracked-files=no")
    return None if output is None else sorted(line[3:] for line in output.splitlines() if line.strip())


def _git(*command: str) -> str | None:
    """``git command``'s output in the checkout the code runs from, or None (no git, or the code
    is not that checkout's own, e.g. installed inside another repository)."""
    root = Path(__file__).resolve().parents[2]
    try:
        top = subprocess.run(["git", "-C", str(root), "rev-parse", "--show-toplevel"], capture_output=True, text=True,
                             timeout=10, check=True).stdout.strip()
        if Path(top).resolve() != root:
            return None
        return subprocess.run(["git", "-C", str(root), *command], capture_output=True, text=True, timeout=10,
                              check=True).stdout
    except (OSError, subprocess.SubprocessError):
        return None


def write_results(
    folder: Path,
    records: Sequence[EpisodeRecord],
    summaries: Sequence[Summary],
    ratios: Sequence[PairedRatio] = (),
    protocol: Protocol | None = None,
    checkpoint: str | Path | None = None,
) -> dict[str, Path]:
    """``episodes.csv``, ``summary.csv`` and ``results.json`` (with :func:`run_metadata`, of the
    ``protocol`` and the PPO row's ``checkpoint``) in ``folder``.

    NaN is written as an empty CSV cell and as JSON ``null``.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = {"episodes": folder / "episodes.csv", "summary": folder / "summary.csv", "results": folder / "results.json"}
    _write_csv(paths["episodes"], [r.row() for r in records], [f for f in EpisodeRecord.__dataclass_fields__ if f != "trace"])
    _write_csv(paths["summary"], [asdict(s) for s in summaries], list(Summary.__dataclass_fields__))
    document = {
        "metadata": run_metadata(protocol, checkpoint),
        "summary": [asdict(s) for s in summaries],
        "comparisons": [asdict(r) for r in ratios],
        "episodes": [r.row() for r in records],
    }
    with open(paths["results"], "w") as f:
        json.dump(_json_ready(document), f, indent=1, allow_nan=False)
    return paths


def _write_csv(path: Path, rows: list[dict], columns: list[str]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: "" if isinstance(v, float) and math.isnan(v) else v for k, v in row.items()})


def _json_ready(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return None if not math.isfinite(float(value)) else float(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value
