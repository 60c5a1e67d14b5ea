"""drone_rad_env.caching: a cached kernel is recompiled when a kernel it calls, in another module, changes."""

import subprocess
import sys
import textwrap

from drone_rad_env.caching import cache_folder, kernel_digest, refresh_stale_kernels

CALLER = """
from numba import njit

from lower.kernels import value


@njit(cache=True)
def call():
    return value()
"""

CALLEE = """
from numba import njit


@njit(cache=True)
def value():
    return {}
"""


def packages(root, value):
    """Package ``upper``'s kernel calls package ``lower``'s, which returns ``value`` (only ``lower`` is rewritten)."""
    for name, source in (("lower", CALLEE.format(value)), ("upper", CALLER)):
        (root / name).mkdir(exist_ok=True)
        (root / name / "__init__.py").write_text("")
        if name == "lower" or not (root / name / "kernels.py").exists():
            (root / name / "kernels.py").write_text(source)


def run(root, refresh: bool) -> str:
    """What the caller's kernel returns in a fresh process, after :func:`refresh_stale_kernels` or not."""
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(root)!r})
        if {refresh}:
            from drone_rad_env.caching import refresh_stale_kernels
            refresh_stale_kernels({str(root / "lower")!r})  # (each package on its import)
            refresh_stale_kernels({str(root / "upper")!r}, below=({str(root / "lower")!r},))
        from upper.kernels import call
        print(call())
    """)
    return subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout.strip()


def test_a_changed_callee_in_another_module_is_recompiled_into_its_caller(tmp_path):
    packages(tmp_path, 1)
    assert run(tmp_path, refresh=True) == "1"  # compiled and cached
    packages(tmp_path, 20)  # the callee's module changes (its size too, which numba's own check sees), the caller's does not
    stale = run(tmp_path, refresh=False)  # numba 0.68 alone: the caller's cache still holds the old callee
    assert stale == "1", "numba alone now sees a changed callee"  # (what the refresh is for)
    assert run(tmp_path, refresh=True) == "20"
    assert run(tmp_path, refresh=True) == "20"  # and stays so


def test_only_a_change_of_a_kernel_module_drops_the_packages_cache(tmp_path):
    packages(tmp_path, 1)
    assert run(tmp_path, refresh=True) == "1"  # cached, with the digest beside
    upper = tmp_path / "upper"
    cache = cache_folder(upper / "kernels.py")
    cached = sorted(p.name for p in cache.glob("kernels.*.nb[ic]"))
    assert cached and (cache / "kernels.digest").exists()
    assert refresh_stale_kernels(upper, below=(tmp_path / "lower",)) == 0  # unchanged
    (upper / "helpers.py").write_text("SCALE = 2\n")  # a module without kernels: nothing to drop
    assert refresh_stale_kernels(upper, below=(tmp_path / "lower",)) == 0
    digest = kernel_digest(tmp_path / "lower")
    (tmp_path / "lower" / "kernels.py").write_text(CALLEE.format(1) + "\n# a comment\n")
    assert kernel_digest(tmp_path / "lower") != digest
    assert refresh_stale_kernels(upper, below=(tmp_path / "lower",)) == len(cached)
    assert not list(cache.glob("kernels.*.nb[ic]"))
    assert refresh_stale_kernels(upper, below=(tmp_path / "lower",)) == 0
