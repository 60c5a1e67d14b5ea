"""The agent's YAML files (hyperparameters, a run's ``config.yml``), read with errors that name them."""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import yaml

__all__ = ["hyperparameters_of", "read_yaml", "real_hyperparameter", "whole_hyperparameter"]


def read_yaml(path: str | Path) -> Any:
    """The YAML document in ``path``, or a ``ValueError`` naming the file and what is wrong."""
    try:
        return yaml.safe_load(Path(path).read_text())
    except OSError as e:
        raise ValueError(f"{path} cannot be read: {e}") from None
    except UnicodeDecodeError as e:  # a binary file (a model, an archive) given for a YAML one
        raise ValueError(f"{path} is not a text file, as a YAML file is: {e}") from None
    except yaml.YAMLError as e:
        raise ValueError(f"{path} is not valid YAML: {e}") from None


def hyperparameters_of(path: str | Path, env_id: str) -> dict[str, Any]:
    """A copy of the entry ``env_id`` of a hyperparameter file keyed by env id (rl-baselines3-zoo's
    layout), with ``env_id`` set; a ``ValueError`` naming the file when it has none."""
    table = read_yaml(path)
    if not isinstance(table, dict) or not isinstance(table.get(env_id), dict):
        raise ValueError(f"{path} has no hyperparameters for {env_id!r}; it has {sorted(map(str, table)) if isinstance(table, dict) else table!r}")
    return dict(copy.deepcopy(table[env_id]), env_id=env_id)


def whole_hyperparameter(value: Any, key: str, minimum: int = 1) -> int:
    """A count read from YAML (which reads ``6e6`` as a string) as an int ``>= minimum``, or a
    ``ValueError`` naming ``key``."""
    number = _finite(value)
    if not (number >= minimum and number == int(number)):
        raise ValueError(f"hyperparameter {key} must be a whole number >= {minimum}, got {value!r}")
    return int(number)


def real_hyperparameter(value: Any, key: str) -> float:
    """A finite number read from YAML as a float, or a ``ValueError`` naming ``key``."""
    number = _finite(value)
    if not math.isfinite(number):
        raise ValueError(f"hyperparameter {key} must be a finite number, got {value!r}")
    return number


def _finite(value: Any) -> float:
    """``value`` as a float, NaN for what is no number (a bool, a word) or not finite (``inf`` as a count)."""
    if isinstance(value, bool):
        return math.nan
    try:
        number = float(value)
    except (TypeError, ValueError):
        return math.nan
    return number if math.isfinite(number) else math.nan
