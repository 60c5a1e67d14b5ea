"""One home for evaluation: the protocol, the one episode loop, the tables, the plots, the paper's figures.

    from agents.evaluation import Chunk, run_chunk
    from agents.evaluation.compare import compare

    compare(policies=["PD", "iLQR"], output="results")         # drone-rad compare --policies PD iLQR
    records = run_chunk(Chunk("default", {}, "iLQR", 1_000_000, 8, told=True))

- :mod:`~agents.evaluation.protocol` (``protocol.yml``): conditions, counts, seeds, policies as data.
- :mod:`~agents.evaluation.episodes`: :func:`run_chunk`, the one episode loop, and its records.
- :mod:`~agents.evaluation.told`: the told-the-source observation rewrite.
- :mod:`~agents.evaluation.policies`: the built-in policies by name and users' ``module:factory``.
- :mod:`~agents.evaluation.tables`: Wilson and paired bootstrap intervals, Markdown, CSV, JSON.
- :mod:`~agents.evaluation.plots`, :mod:`~agents.evaluation.paper`, :mod:`~agents.evaluation.compare`.
- :mod:`~agents.evaluation.calibration`: the belief's calibration table (``drone-rad calibration``).
- :mod:`~agents.evaluation.distributed`: the chunks as Ray tasks (``drone-rad compare --ray``; needs Ray).

Nothing below ``agents/evaluation`` is imported by the environment or the experts: this package
sits at the top of the import graph.
"""

from agents.evaluation.episodes import Chunk, EpisodeRecord, Trace, merge_records, plan_chunks, run_chunk, run_chunks, run_episodes
from agents.evaluation.policies import BUILTIN_POLICIES, resolve_policy
from agents.evaluation.protocol import PROTOCOL, Condition, Protocol, load_protocol
from agents.evaluation.tables import (PairedRatio, Summary, format_table, paired_time_ratio, pairwise_ratios, summarise,
                                      wilson_interval, write_results)
from agents.evaluation.told import TellTheSource

__all__ = [
    "BUILTIN_POLICIES",
    "PROTOCOL",
    "Chunk",
    "Condition",
    "EpisodeRecord",
    "PairedRatio",
    "Protocol",
    "Summary",
    "TellTheSource",
    "Trace",
    "format_table",
    "load_protocol",
    "merge_records",
    "paired_time_ratio",
    "pairwise_ratios",
    "plan_chunks",
    "resolve_policy",
    "run_chunk",
    "run_chunks",
    "run_episodes",
    "summarise",
    "wilson_interval",
    "write_results",
]

