"""The benchmark protocol as data: conditions, episode counts, seeds and policies in one YAML file.

:func:`load_protocol` reads ``protocol.yml`` beside this module (or a file of the same form)
and checks every entry before anything runs, so that a typo is an error naming the file and
the key, not a silently different benchmark. A :class:`Protocol` is plain data: it can be
written back (:meth:`Protocol.as_dict`, recorded in ``results.json``) and narrowed for one run
(:meth:`Protocol.select`).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

import drone_rad_env  # registers the DroneRad ids
from agents.evaluation.policies import check_policy_spec
from drone_rad_env import PRESETS, DroneRadConfig

__all__ = ["PROTOCOL", "Condition", "Protocol", "load_protocol", "protocol_from_dict"]

PROTOCOL = Path(__file__).with_name("protocol.yml")
"""The shipped protocol, the one ``drone-rad compare`` runs by default."""

_TOP_KEYS = ("env_id", "first_seed", "chunk_size", "policies", "reference", "told_the_source", "bootstrap", "ranking",
             "conditions")
_OPTIONAL_TOP_KEYS = ("ranking",)
_CONDITION_KEYS = ("description", "env", "episodes", "scenarios")
_BOOTSTRAP_KEYS = ("resamples", "seed")
_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")
"""What a condition's name may be: it names files of a run."""
_FORBIDDEN_ENV_KEYS = {
    "max_episode_steps": "the time limit is the environment's own (30 s) in every condition",
    "scenario": "name presets under the condition's 'scenarios' instead",
}


@dataclass(frozen=True)
class Condition:
    """One condition of the benchmark.

    Attributes:
        name: the condition's name (a key of the protocol's ``conditions``).
        env: the environment keywords (fields of :class:`~drone_rad_env.DroneRadConfig`).
        episodes: episodes per policy; per preset when ``scenarios`` is given.
        scenarios: preset names flown instead of random scenes (empty: the env's random scenes).
        description: what the condition means physically, for tables and docs.
    """

    name: str
    env: Mapping[str, Any]
    episodes: int
    scenarios: tuple[str, ...] = ()
    description: str = ""

    def __post_init__(self) -> None:
        # (a name becomes part of the files a run writes, trajectories_<name>.png among them)
        if not isinstance(self.name, str) or not _NAME.fullmatch(self.name):
            raise ValueError(f"a condition's name must be letters, digits, '_', '-' or '.', not starting with '.' or "
                             f"'-' (it names the run's files), got {self.name!r}")
        object.__setattr__(self, "episodes", _integer(self.episodes, f"condition {self.name!r}'s episodes", 1))
        if not isinstance(self.env, Mapping):
            raise ValueError(f"condition {self.name!r}'s env must be a mapping of environment keywords, got {self.env!r}")
        scenarios = (self.scenarios,) if isinstance(self.scenarios, str) else tuple(self.scenarios)
        unknown = [s for s in scenarios if not isinstance(s, str) or s not in PRESETS]
        if unknown:
            raise ValueError(f"condition {self.name!r}'s scenarios must be presets of {sorted(PRESETS)}, got {unknown}")
        if len(set(scenarios)) != len(scenarios):
            raise ValueError(f"condition {self.name!r} lists a preset twice: {list(scenarios)} (a preset is one scene, "
                             "its episodes one per seed)")
        object.__setattr__(self, "scenarios", scenarios)

    def groups(self) -> list[tuple[str | None, dict[str, Any]]]:
        """``(preset or None, env keywords)`` for each set of scenes the condition flies."""
        if not self.scenarios:
            return [(None, dict(self.env))]
        return [(preset, {**self.env, "scenario": preset}) for preset in self.scenarios]

    @property
    def total_episodes(self) -> int:
        """Episodes per policy over all of the condition's groups."""
        return self.episodes * max(1, len(self.scenarios))

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"description": self.description, "env": _plain(self.env), "episodes": self.episodes}
        if self.scenarios:
            out["scenarios"] = list(self.scenarios)
        return out


@dataclass(frozen=True)
class Protocol:
    """The whole benchmark: which conditions, how many episodes from which seed, which policies.

    Attributes:
        env_id: the registered environment every condition is flown in.
        first_seed: episode ``i`` of a condition is the env's scene of seed ``first_seed + i``.
        chunk_size: episodes stepped as one batch (results do not depend on it).
        policies: the default rows: built-in names or ``"module:factory"``.
        reference: the policy the search overhead is measured against (the oracle).
        told_the_source: also fly every scene with the truth in the observation's belief.
        bootstrap_resamples, bootstrap_seed: the paired bootstrap of time ratios.
        ranking: the conditions shown in the ranking figure.
        conditions: the conditions by name, in the file's order.
        source: where the protocol was read from (for messages and the record).
    """

    env_id: str
    first_seed: int
    chunk_size: int
    policies: tuple[str, ...]
    reference: str
    told_the_source: bool
    bootstrap_resamples: int
    bootstrap_seed: int
    conditions: Mapping[str, Condition]
    ranking: tuple[str, ...] = ()
    source: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "first_seed", _integer(self.first_seed, "first_seed", 0))
        object.__setattr__(self, "chunk_size", _integer(self.chunk_size, "chunk_size", 1))
        if not isinstance(self.conditions, Mapping) or not all(isinstance(c, Condition) for c in self.conditions.values()):
            raise ValueError(f"a protocol's conditions must be a mapping of names to Conditions, got {self.conditions!r}")

    def select(self, conditions: Sequence[str] | None = None, *, episodes: int | None = None,
               first_seed: int | None = None) -> Protocol:
        """This protocol narrowed to some ``conditions`` (in the order given; a string is one), with every
        condition's episode count set to ``episodes`` (presets keep theirs: a preset is one
        scene) and the seeds starting at ``first_seed``.

        Raises:
            ValueError: an unknown condition, or a count or seed that is not a valid integer.
        """
        names = list(self.conditions) if conditions is None else [conditions] if isinstance(conditions, str) else list(conditions)
        unknown = [name for name in names if name not in self.conditions]
        if unknown:
            raise ValueError(f"unknown condition(s) {unknown}; the protocol has {list(self.conditions)}")
        if not names:
            raise ValueError("select at least one condition")
        episodes = None if episodes is None else _integer(episodes, "episodes", 1)
        chosen = {}
        for name in dict.fromkeys(names):
            condition = self.conditions[name]
            if episodes is not None and not condition.scenarios:
                condition = replace(condition, episodes=episodes)
            chosen[name] = condition
        seed = self.first_seed if first_seed is None else _integer(first_seed, "seed", 0)
        return replace(self, conditions=chosen, first_seed=seed, ranking=tuple(c for c in self.ranking if c in chosen))

    def as_dict(self) -> dict[str, Any]:
        """The protocol in the file's form (``load_protocol`` of it gives it back)."""
        return {
            "env_id": self.env_id, "first_seed": self.first_seed, "chunk_size": self.chunk_size,
            "policies": list(self.policies), "reference": self.reference, "told_the_source": self.told_the_source,
            "bootstrap": {"resamples": self.bootstrap_resamples, "seed": self.bootstrap_seed},
            "ranking": list(self.ranking),
            "conditions": {name: condition.as_dict() for name, condition in self.conditions.items()},
        }


def load_protocol(path: str | Path | None = None) -> Protocol:
    """Read and check a protocol file (the shipped ``protocol.yml`` by default).

    Raises:
        ValueError: the file cannot be read or is not YAML, or an entry is missing, unknown or
            invalid; the message names the file and the key.
    """
    if path is not None and not isinstance(path, (str, Path)):
        raise ValueError(f"a protocol is read from a file path (a str or Path), got {type(path).__name__}; "
                         "protocol_from_dict takes one as data")
    path = PROTOCOL if path is None else Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ValueError(f"cannot read the protocol {path}: {e.strerror or e}") from None
    except UnicodeDecodeError as e:
        raise ValueError(f"the protocol {path} is not a text file, as a YAML file is: {e}") from None
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)
    except yaml.YAMLError as e:
        detail = " ".join(str(e).split())
        raise ValueError(f"the protocol {path} is not valid YAML: {detail}") from None
    return protocol_from_dict(data, source=str(path))


class _UniqueKeyLoader(yaml.SafeLoader):
    """YAML's safe loader, refusing a key given twice in one mapping (plain YAML keeps the last:
    a second ``first_seed`` would silently be the benchmark's)."""

    def construct_mapping(self, node, deep=False):
        keys = [self.construct_object(key, deep=deep) for key, _ in node.value]
        twice = next((key for i, key in enumerate(keys) if key in keys[:i]), None)
        if twice is not None:
            raise yaml.constructor.ConstructorError(None, None, f"the key {twice!r} is given twice", node.start_mark)
        return super().construct_mapping(node, deep=deep)


def protocol_from_dict(data: Any, source: str = "<dict>") -> Protocol:
    """A :class:`Protocol` from the file's form, checked as :func:`load_protocol` checks a file."""

    def fail(key: str, message: str) -> ValueError:
        return ValueError(f"{source}: {key}: {message}")

    if not isinstance(data, Mapping):
        raise ValueError(f"{source}: a protocol is a mapping of {list(_TOP_KEYS)}, got {type(data).__name__}")
    _known(data, _TOP_KEYS, "", fail, optional=_OPTIONAL_TOP_KEYS)
    env_id = data["env_id"]
    if not isinstance(env_id, str) or env_id not in drone_rad_env.ENV_IDS:
        raise fail("env_id", f"must be one of DroneRad's ids {list(drone_rad_env.ENV_IDS)}, got {env_id!r}")
    first_seed = _field(data["first_seed"], "first_seed", 0, fail)
    chunk_size = _field(data["chunk_size"], "chunk_size", 1, fail)
    if not isinstance(data["told_the_source"], bool):
        raise fail("told_the_source", f"must be true or false, got {data['told_the_source']!r}")
    bootstrap = data["bootstrap"]
    if not isinstance(bootstrap, Mapping):
        raise fail("bootstrap", f"must be a mapping of {list(_BOOTSTRAP_KEYS)}, got {bootstrap!r}")
    _known(bootstrap, _BOOTSTRAP_KEYS, "bootstrap.", fail)
    resamples = _field(bootstrap["resamples"], "bootstrap.resamples", 1, fail)
    bootstrap_seed = _field(bootstrap["seed"], "bootstrap.seed", 0, fail)
    policies = _policies(data["policies"], "policies", fail)
    reference = data["reference"]
    try:
        check_policy_spec(reference)
    except ValueError as e:
        raise fail("reference", str(e)) from None

    raw = data["conditions"]
    if not isinstance(raw, Mapping) or not raw:
        raise fail("conditions", f"must be a non-empty mapping of condition names to conditions, got {raw!r}")
    conditions = {str(name): _condition(str(name), value, fail) for name, value in raw.items()}
    ranking = data.get("ranking", []) or []
    if not isinstance(ranking, list) or any(name not in conditions for name in ranking) or len(set(ranking)) != len(ranking):
        raise fail("ranking", f"must list conditions of this protocol ({list(conditions)}), got {ranking!r}")
    return Protocol(
        env_id=env_id, first_seed=first_seed, chunk_size=chunk_size, policies=policies, reference=reference,
        told_the_source=data["told_the_source"], bootstrap_resamples=resamples, bootstrap_seed=bootstrap_seed,
        conditions=conditions, ranking=tuple(ranking), source=source,
    )


def _condition(name: str, value: Any, fail) -> Condition:
    where = f"conditions.{name}"
    if not isinstance(value, Mapping):
        raise fail(where, f"must be a mapping of {list(_CONDITION_KEYS)}, got {value!r}")
    _known(value, _CONDITION_KEYS, f"{where}.", fail, optional=("description", "scenarios", "env"))
    episodes = _field(value["episodes"], f"{where}.episodes", 1, fail)
    env = value.get("env", {}) or {}
    if not isinstance(env, Mapping):
        raise fail(f"{where}.env", f"must be a mapping of environment keywords, got {env!r}")
    scenarios = value.get("scenarios", []) or []
    if not isinstance(scenarios, list) or any(not isinstance(s, str) or s not in PRESETS for s in scenarios):
        raise fail(f"{where}.scenarios", f"must list presets of {sorted(PRESETS)}, got {scenarios!r}")
    description = value.get("description", "")
    if not isinstance(description, str):
        raise fail(f"{where}.description", f"must be text, got {description!r}")
    env = dict(env)
    for key, reason in _FORBIDDEN_ENV_KEYS.items():
        if key in env:
            raise fail(f"{where}.env.{key}", f"not allowed: {reason}")
    try:
        DroneRadConfig.from_keywords(**env, **({"scenario": scenarios[0]} if scenarios else {}))
    except (ValueError, TypeError) as e:  # TypeError: a value of a kind the dataclass itself refuses
        raise fail(f"{where}.env", str(e)) from None
    try:
        return Condition(name=name, env=env, episodes=episodes, scenarios=tuple(scenarios), description=description)
    except ValueError as e:  # (the name, or a preset listed twice)
        raise fail(where, str(e)) from None


def _policies(value: Any, key: str, fail) -> tuple[str, ...]:
    if not isinstance(value, list) or not value:
        raise fail(key, f"must be a non-empty list of policies, got {value!r}")
    for spec in value:
        try:
            check_policy_spec(spec)
        except ValueError as e:
            raise fail(key, str(e)) from None
    if len(set(value)) != len(value):
        raise fail(key, f"lists a policy twice: {value!r}")
    return tuple(value)


def _known(mapping: Mapping, keys: Sequence[str], prefix: str, fail, optional: Sequence[str] = ()) -> None:
    """Refuse a key of ``mapping`` not in ``keys`` and a missing one not in ``optional``;
    ``prefix`` is the mapping's path in the file (``"conditions.weak."``), for the message."""
    unknown = [k for k in mapping if k not in keys]
    if unknown:
        raise fail(f"{prefix}{unknown[0]}", f"unknown key; the keys here are {list(keys)}")
    missing = [k for k in keys if k not in mapping and k not in optional]
    if missing:
        raise fail(f"{prefix}{missing[0]}", "missing")


def _integer(value: Any, name: str, minimum: int) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _field(value: Any, key: str, minimum: int, fail) -> int:
    try:
        return _integer(value, key, minimum)
    except ValueError:
        raise fail(key, f"must be an integer >= {minimum}, got {value!r}") from None


def _plain(value: Any) -> Any:
    """YAML/JSON-ready copies: tuples as lists, numpy scalars as Python numbers."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
