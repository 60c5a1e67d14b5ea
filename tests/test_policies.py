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
