"""numba's on-disk cache kept honest across modules: a kernel is recompiled when a kernel it calls changes.

numba keys each cached kernel on its own source file alone (a hash of the file): a kernel that
calls a kernel of another module keeps the machine code it was compiled with after that other
module changes, and runs the old callee, silently (numba documents this limitation of
``cache=True``). So each package of the project calls :func:`refresh_stale_kernels` when it
is imported, before any of its kernels runs: it hashes the package's kernel modules (every
module that compiles one with numba) with those of the packages below it, and where a module's cache
folder holds kernels cached for another digest, it removes them, so that they compile again
on their first call. A fresh cache, or an edit of any kernel module the package's kernels may
call (a comment too), recompiles once; an unchanged tree costs the hash, a few milliseconds.

The rule this rests on: a kernel reads only kernel modules, their kernels and their constants
(numba freezes a global's value into the machine code); ``tests/test_caching.py`` holds every
kernel of the project to it. The limit: a process that imported the old sources and is still
running when they change can cache a kernel for a new argument type after the refresh; restart
such processes after an edit of a kernel.

The cache folder of a module is the one numba itself picks (``NUMBA_CACHE_DIR``, else the
module's ``__pycache__``, else the user-wide cache), asked of numba's own per-function cache:
numba has no call that drops a file's cached kernels, hence this module.
"""

from __future__ import annotations

import hashlib
import os
import warnings
from pathlib import Path

from numba.core.caching import FunctionCache

__all__ = ["cache_folder", "kernel_digest", "kernel_modules", "refresh_stale_kernels"]

_KERNEL_MARK = b"njit" b"("  # what a kernel module's source holds (spelt apart, so that this module does not)


def kernel_modules(folder: str | Path) -> list[Path]:
    """The package's modules (its subpackages' too) that compile with numba, in a fixed order
    (editors' hidden files and broken links skipped)."""
    paths = (path for path in Path(folder).rglob("*.py") if not path.name.startswith(".") and path.is_file())
    return sorted(path for path in paths if _KERNEL_MARK in path.read_bytes())


def kernel_digest(folder: str | Path) -> str:
    """The SHA-256 of the package's kernel modules' paths (relative to ``folder``) and sources."""
    folder = Path(folder)
    digest = hashlib.sha256()
    for path in kernel_modules(folder):
        digest.update(path.relative_to(folder).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def cache_folder(module: str | Path) -> Path | None:
    """The folder numba caches the kernels of the module file ``module`` in (None: nowhere)."""
    probe = {}
    exec(compile("def probe():\n    pass\n", str(module), "exec"), probe)  # a function "defined" in that file
    try:
        return Path(FunctionCache(probe["probe"]).cache_path)
    except RuntimeError:  # (numba has no locator for the file: it caches nothing of it)
        return None


def refresh_stale_kernels(folder: str | Path, below: tuple[str | Path, ...] = ()) -> int:
    """Drop the cached kernels of the package in ``folder`` that were cached before a change of its
    kernel modules or of those of the packages in ``below`` (the packages its kernels call);
    returns the number of cache files removed.

    Each kernel module's cache folder keeps the digest its kernels were cached for beside them
    (``<module>.digest``); where it differs, the module's index and data files (``<module>.*.nbi``
    and ``.nbc``) go, and the new digest is written. Where the sources or the cache cannot be
    read or written, a ``RuntimeWarning`` says so and nothing is dropped: the package still
    imports, and its cached kernels may be stale.
    """
    folder = Path(folder)
    try:
        return _refresh(folder, below)
    except OSError as error:
        warnings.warn(f"numba's cached kernels of {folder} were not checked against their sources ({error}); "
                      f"after an edit of a kernel, delete the *.nbi and *.nbc files of its cache", RuntimeWarning,
                      stacklevel=2)
        return 0


def _refresh(folder: Path, below) -> int:
    digest = hashlib.sha256("".join(kernel_digest(f) for f in (folder, *below)).encode()).hexdigest()
    removed = 0
    for module in kernel_modules(folder):
        cache = cache_folder(module)
        if cache is None:
            continue
        stamp = cache / f"{module.stem}.digest"
        try:
            if stamp.read_bytes() == digest.encode():
                continue
        except FileNotFoundError:  # no digest yet: whatever is cached for the module predates it
            pass
        for stale in (*cache.glob(f"{module.stem}.*.nbi"), *cache.glob(f"{module.stem}.*.nbc")):
            stale.unlink(missing_ok=True)  # (another process may have removed it first)
            removed += 1
        partial = stamp.with_name(f"{stamp.name}.{os.getpid()}")
        partial.write_text(digest)
        os.replace(partial, stamp)  # whole, for another process importing at the same time
    return removed
