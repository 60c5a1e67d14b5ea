"""agents.evaluation.policies: a user's ``module:factory`` is imported from the current directory."""

import sys

from agents.evaluation import resolve_policy


def test_a_users_policy_module_is_found_in_the_current_directory(tmp_path, monkeypatch):
    """As ``python -m`` would: the console script has no current directory on sys.path."""
    (tmp_path / "policy_in_the_cwd.py").write_text("def make(env):\n    return env\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    before = list(sys.path)
    try:
        factory = resolve_policy("policy_in_the_cwd:make")
    finally:
        sys.modules.pop("policy_in_the_cwd", None)
    assert factory.__module__ == "policy_in_the_cwd" and factory("env") == "env"
    assert sys.path == before  # restored
