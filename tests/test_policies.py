"""agents.evaluation.policies: a user's ``module:factory`` is imported from the current directory."""

import sys

from agents.evaluation import resolve_policy


def test_a_users_policy_module_is_found_in_the_current_directory(tmp_path, monkeypatch):
    """As ``python -m`` would: the console script has no current directory on sys.path."""
    (tmp_path / "policy_in_the_cwd.py").write_text("def make(env):\n    from sibling_of_the_policy import wrap\n    return wrap(env)\n")
    (tmp_path / "sibling_of_the_policy.py").write_text("def wrap(env):\n    return [env]\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    try:
        factory = resolve_policy("policy_in_the_cwd:make")
        assert factory.__module__ == "policy_in_the_cwd"
        assert factory("env") == ["env"]  # a sibling imported later, by the factory, is found too
    finally:
        sys.modules.pop("policy_in_the_cwd", None)
        sys.modules.pop("sibling_of_the_policy", None)


def test_a_users_module_or_factory_that_fails_is_a_value_error_naming_the_policy(tmp_path, monkeypatch):
    import pytest

    from agents.evaluation.policies import build_policy

    (tmp_path / "policy_that_raises.py").write_text("raise RuntimeError('no licence')\n")
    (tmp_path / "policy_of_no_args.py").write_text("def make():\n    return None\n"
                                                   "def broken(env):\n    return len(env, 2)\n")
    monkeypatch.chdir(tmp_path)
    try:
        with pytest.raises(ValueError, match=r"policy_that_raises:make.*importing the module policy_that_raises failed: "
                                             r"RuntimeError: no licence"):
            resolve_policy("policy_that_raises:make")
        with pytest.raises(ValueError, match=r"policy_of_no_args:make.*cannot be called as factory\(env\)"):
            build_policy(resolve_policy("policy_of_no_args:make"), "env", "policy_of_no_args:make")
        with pytest.raises(TypeError, match="len"):  # a factory that takes the env: its own error is left as it is
            build_policy(resolve_policy("policy_of_no_args:broken"), "env", "policy_of_no_args:broken")
    finally:
        sys.modules.pop("policy_that_raises", None)
        sys.modules.pop("policy_of_no_args", None)
