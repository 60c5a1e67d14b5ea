"""The agent's files: its YAML files (hyperparameters, a run's ``config.yml``), read with errors
that name them, and the output folders the commands write (``train``, ``compare``,
``calibration``, ``paper``): checked before anything runs, and written whole, an earlier run's
files replaced only once every new one is there (:func:`staged_output`, :func:`move_into_place`)."""

from __future__ import annotations

import copy
import errno
import math
import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import yaml

__all__ = ["check_output_folder", "hyperparameters_of", "mixture_shares", "move_into_place", "output_files", "read_yaml",
           "real_hyperparameter", "report_replaced", "staged_output", "whole_hyperparameter"]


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


def mixture_shares(mixture: Any) -> list[float]:
    """The shares of a training mixture (``mixture`` in the hyperparameters and in a run's
    ``config.yml``: a list of ``{share, keywords}``), checked; ``[]`` without one (an empty or
    absent mixture). A ``ValueError`` names what is wrong: training and loading read a mixture
    alike, so a run that trains is a run that loads, and a bad one loads as no run."""
    if not mixture:
        return []
    if not isinstance(mixture, list) or not all(isinstance(m, dict) and "share" in m for m in mixture):
        raise ValueError(f"mixture must be a list of {{share, keywords}}, got {mixture!r}")
    for i, m in enumerate(mixture):
        if not set(m) <= {"share", "keywords"}:
            raise ValueError(f"mixture group {i} has unknown keys {sorted(map(str, set(m) - {'share', 'keywords'}))}; "
                             "a group is {share, keywords}")
        if not isinstance(m.get("keywords") or {}, dict):
            raise ValueError(f"mixture group {i}'s keywords must be a mapping of environment keywords, got {m['keywords']!r}")
    shares = [real_hyperparameter(m["share"], f"mixture group {i}'s share") for i, m in enumerate(mixture)]
    if any(share <= 0 for share in shares):
        raise ValueError(f"mixture shares must be positive, got {shares}")
    return shares


def check_output_folder(output: str | Path) -> Path:
    """``output`` as a path, checked (not made) before a command runs: a ``ValueError`` where it is
    a file, and the ``NotADirectoryError`` that making it would raise where a file lies on its
    way; so that a run is neither flown nor trained for nothing, and leaves no folder behind when
    it fails before writing."""
    output = Path(output)
    if output.exists() and not output.is_dir():
        raise ValueError(f"the output {output} is a file; give a folder (it is made if it does not exist)")
    ancestor = output.absolute().parent
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR), str(output))
    return output


def output_files(folder: Path, patterns: Iterable[str]) -> list[Path]:
    """The files in ``folder`` that match any of the glob ``patterns``, sorted."""
    return sorted({path for pattern in patterns for path in folder.glob(pattern) if path.is_file()})


def move_into_place(staging: Path, folder: Path, patterns: Sequence[str]) -> int:
    """Every earlier run's output in ``folder`` (the files of ``patterns``) removed, with the
    folders that removal empties, then the files staged in ``staging`` moved in and ``staging``
    removed; returns how many earlier files there were (:func:`report_replaced` says so)."""
    earlier = output_files(folder, patterns)
    for path in earlier:
        path.unlink()
    for parent in sorted({p for path in earlier for p in path.parents if folder in p.parents}, key=lambda p: -len(p.parts)):
        if not any(parent.iterdir()):  # (an earlier RLlib run's rllib_module/, say; not one that holds other files)
            parent.rmdir()
    for path in sorted(staging.rglob("*")):
        if path.is_file():
            target = folder / path.relative_to(staging)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.move(path, target)  # (a rename; a copy where the folder is another file system's)
    shutil.rmtree(staging)
    return len(earlier)


def report_replaced(count: int, folder: Path) -> None:
    """The line every command prints when its run replaced ``count`` files of an earlier run in
    ``folder`` (nothing for none)."""
    if count:
        print(f"replaced {count} files of an earlier run in {folder}/", flush=True)


@contextmanager
def staged_output(output: Path, patterns: Sequence[str], *, echo: bool = True) -> Iterator[Path]:
    """A staging folder beside ``output`` (in its parent) to write a command's files into.

    Once the block has written them all, ``output`` is made if need be and its earlier files of
    ``patterns`` are replaced by the staged ones (:func:`move_into_place`; with ``echo``,
    :func:`report_replaced` says how many); an error or an interrupt in the block removes the
    staging folder and leaves ``output`` as it was: the earlier run whole, and no folder where
    there was none."""
    output = Path(output)
    parent = output.absolute().parent
    made = [folder for folder in (parent, *parent.parents) if not folder.exists()]  # (the parents made for it)
    parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{output.absolute().name}.", suffix=".staging", dir=parent))
    try:
        yield staging
        output.mkdir(exist_ok=True)
        replaced = move_into_place(staging, output, patterns)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        for folder in made:  # (innermost first; none that something else has been put in since)
            if not any(folder.iterdir()):
                folder.rmdir()
        raise
    if echo:
        report_replaced(replaced, output)
