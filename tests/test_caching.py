"""drone_rad_env.caching: a cached kernel is recompiled when a kernel it calls, in another module, changes."""

import subprocess
import sys
import textwrap

from drone_rad_env.caching import cache_folder, kernel_digest, kernel_modules, refresh_stale_kernels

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


def test_every_kernel_reads_only_kernel_modules():
    # The refresh hashes the kernel modules alone: a kernel that read a constant of another module
    # would keep its old value (numba freezes it into the machine code) after that module changed.
    import ast
    import importlib
    import importlib.util
    import types
    from pathlib import Path

    from numba.core.registry import CPUDispatcher

    roots = {name: Path(importlib.util.find_spec(name).origin).parent for name in ("drone_rad_env", "baselines", "agents")}
    kernel_files = {path for root in roots.values() for path in kernel_modules(root)}
    checked, crossing, foreign = 0, 0, []
    for path in sorted(kernel_files):
        root = next(name for name, folder in roots.items() if folder in path.parents)
        name = ".".join((root, *path.relative_to(roots[root]).with_suffix("").parts)).removesuffix(".__init__")
        module = importlib.import_module(name)
        imported = {alias.asname or alias.name: node.module for node in ast.walk(ast.parse(path.read_text()))
                    if isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").split(".")[0] in roots
                    for alias in node.names}
        kernels = [k for k in vars(module).values() if isinstance(k, CPUDispatcher) and k.py_func.__module__ == name]
        used = set()
        for kernel in kernels:
            codes = [kernel.py_func.__code__]
            while codes:
                code = codes.pop()
                used.update(code.co_names)
                codes.extend(c for c in code.co_consts if isinstance(c, types.CodeType))
        checked += len(kernels)
        for global_name in sorted(used & imported.keys()):
            value = getattr(module, global_name)
            home = getattr(value, "__file__", None) if isinstance(value, types.ModuleType) else None
            if isinstance(value, CPUDispatcher):
                home = value.py_func.__code__.co_filename
            home = Path(home or importlib.util.find_spec(imported[global_name]).origin)
            if home not in kernel_files:
                foreign.append(f"{name}: {global_name} from {imported[global_name]}")
            crossing += 1
    assert checked > 50 and crossing > 20  # every package's kernels were found, and the names they import
    assert not foreign, foreign


def test_an_editors_lock_file_and_a_file_of_another_encoding_do_not_stop_the_import(tmp_path):
    packages(tmp_path, 1)
    upper = tmp_path / "upper"
    (upper / ".#kernels.py").symlink_to(tmp_path / "nowhere")  # emacs's lock while a buffer is modified
    (upper / "latin.py").write_bytes("# caf\xe9\n".encode("latin-1"))
    assert [p.name for p in kernel_modules(upper)] == ["kernels.py"]
    assert refresh_stale_kernels(upper) == 0  # nothing cached yet; the digest written
    assert refresh_stale_kernels(upper) == 0
