"""The policies the benchmark can run, by name, and users' own as ``module:factory``.

A policy is any object with stable-baselines3's ``predict(observation, state=None,
episode_start=None, deterministic=True) -> (actions, state)`` over the batched observations of
a vector env. It is built from the env it will fly in by a *factory*, ``factory(env)``. The
built-in names resolve lazily, on first use, so that the suite runs whatever of them is
installed, and a missing one is a clear error rather than an import failure of the whole
package:

========  ==========================================================================
name      factory
========  ==========================================================================
PD        ``baselines.PDExpert`` (the paper's PD law in Algorithm 1)
iLQR      ``baselines.ILQRExpert`` (eq. 14 with the obstacle cost, Algorithm 1)
Info      ``baselines.InfoExpert`` (chooses where to measure by expected information gain)
PPO       ``agents.agent.PPOAgent.load(env, checkpoint)`` (the shipped checkpoint by default)
Oracle    ``baselines.OracleExpert`` (the iLQR told the true source: the reference)
========  ==========================================================================

Any other spec ``"package.module:factory"`` imports ``factory`` (a dotted attribute path is
allowed, e.g. ``"mypkg.policies:MyPolicy.build"``) from ``package.module`` and calls it with
the env; the row is named by the spec string.
"""

from __future__ import annotations

import importlib
import inspect
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["BUILTIN_POLICIES", "PolicyFactory", "check_policy_spec", "resolve_policy"]

PolicyFactory = Callable[[Any], Any]
"""``factory(env) -> policy``: builds a policy with ``predict`` for the env it will fly in."""

BUILTIN_POLICIES = {
    "PD": ("baselines", "PDExpert"),
    "iLQR": ("baselines", "ILQRExpert"),
    "Info": ("baselines", "InfoExpert"),
    "PPO": ("agents.agent", "PPOAgent"),
    "Oracle": ("baselines", "OracleExpert"),
}
"""Built-in policy names and where their classes live (imported only when used)."""


def check_policy_spec(spec: Any) -> str:
    """``spec`` if it has the form of a policy (a built-in name or ``module:factory``), without importing it.

    Raises:
        ValueError: anything else, naming the built-in policies.
    """
    if isinstance(spec, str) and spec in BUILTIN_POLICIES:
        return spec
    if isinstance(spec, str) and spec.count(":") == 1 and all(part.strip() for part in spec.split(":")):
        return spec
    raise ValueError(f"unknown policy {spec!r}; a policy is one of {list(BUILTIN_POLICIES)} or 'module:factory'")


def resolve_policy(spec: str, checkpoint: str | Path | None = None) -> PolicyFactory:
    """The factory of the policy ``spec``; ``checkpoint`` is the PPO run folder (the shipped one by default).

    Raises:
        ValueError: an unknown name, a module or attribute that cannot be imported (for a
            built-in policy that is not installed yet, the message says which class is missing),
            or a factory that is not callable.
    """
    check_policy_spec(spec)
    if spec == "PPO":
        agent_class = _import("agents.agent", "PPOAgent", spec)

        def load_ppo(env):
            return agent_class.load(env) if checkpoint is None else agent_class.load(env, Path(checkpoint))

        return load_ppo
    module, attribute = BUILTIN_POLICIES.get(spec) or spec.split(":")
    factory = _import(module.strip(), attribute.strip(), spec)
    if not callable(factory):
        raise ValueError(f"policy {spec!r}: {module}:{attribute} is not callable (a factory takes the env and returns a policy)")
    return factory


def build_policy(factory: PolicyFactory, env, spec: str):
    """``factory(env)``, checked to be a policy (an object with a callable ``predict``)."""
    try:
        policy = factory(env)
    except TypeError as e:
        if not _takes_one_argument(factory):
            raise ValueError(f"policy {spec!r}: its factory cannot be called as factory(env): {e}") from None
        raise
    if not callable(getattr(policy, "predict", None)):
        raise ValueError(f"policy {spec!r}: its factory returned {type(policy).__name__}, which has no predict()")
    return policy


def _takes_one_argument(factory) -> bool:
    """Whether ``factory`` can be called with one positional argument (the env)."""
    try:
        inspect.signature(factory).bind(None)
    except TypeError:
        return False
    except ValueError:  # no signature to read (a builtin): take the call's own error as it is
        return True
    return True


def _import(module: str, attribute: str, spec: str):
    """``module.attribute`` for the policy ``spec``. For a user's module the current directory
    goes first on ``sys.path``, as ``python -m`` puts it there (the console script does not), so
    that ``drone-rad compare --policy mypolicy:make`` works from the module's own folder; it stays
    there, because the module may import its siblings later, in its factory or its ``predict``."""
    cwd = os.getcwd()
    if spec not in BUILTIN_POLICIES and cwd not in sys.path and "" not in sys.path:
        sys.path.insert(0, cwd)
    try:
        target = importlib.import_module(module)
    except ImportError as e:
        raise ValueError(f"policy {spec!r} needs the module {module}, which cannot be imported: {e}") from None
    except Exception as e:  # the user's module fails as it is imported: its own error, named
        raise ValueError(f"policy {spec!r}: importing the module {module} failed: {type(e).__name__}: {e}") from e
    for name in attribute.split("."):
        try:
            target = getattr(target, name)
        except AttributeError:
            what = f"{module}.{attribute}"
            hint = " (it is not written yet or not installed)" if spec in BUILTIN_POLICIES else ""
            raise ValueError(f"policy {spec!r} needs {what}, which does not exist{hint}") from None
    return target
