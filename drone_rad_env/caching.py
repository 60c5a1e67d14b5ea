"""numba's on-disk cache kept honest across modules: a kernel is recompiled when a kernel it calls changes.

numba keys each cached kernel on its own source file alone (a hash of the file): a kernel that
calls a kernel of another module keeps the machine code it was compiled with after that other
module changes, and runs the old callee, silently (numba documents this limitation of
``cache=True``). So each package of the project calls :func:`refresh_stale_kernels` when it
is imported, before any of its kernels runs: it hashes the package's kernel modules (every
module that uses ``njit``) with those of the packages below it, and where a module's cache
folder holds kernels cached for another digest, it removes them, so that they compile again
on their first call. A fresh cache, or a change of any kernel the package's kernels may call,
recompiles once; an unchanged tree costs the hash, about a millisecond.

The cache folder of a module is the one numba itself picks (``NUMBA_CACHE_DIR``, else the
module's ``__pycache__``, else the user-wide cache), found through numba's own locators:
numba has no public call that names it or drops a file's cache, hence this module.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from numba.core.caching import CacheImpl

__all__ = ["kernel_digest", "refresh_stale_kernels"]


def _kernel_modules(folder: Path) -> list[Path]:
    """The package's modules (its subpackages' too) that compile with numba, in a fixed order."""
    return sorted(path for path in folder.rglob("*.py") if "njit" in path.read_text(encoding="utf-8"))


def kernel_digest(folder: str | Path) -> str:
    """The SHA-256 of the package's kernel modules' paths (relative to ``folder``) and sources."""
    folder = Path(folder)
    digest = hashlib.sha256()
    for path in _kernel_modules(folder):
        digest.update(path.relative_to(folder).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def _probe():
    """A function for numba's locators, which read a function's first line."""


def cache_folder(module: str | Path) -> Path | None:
    """The folder numba caches the kernels of the module file ``module`` in (None: it caches them nowhere)."""
    for locator_class in CacheImpl._locator_classes:
        locator = locator_class.from_function(_probe, str(module))
        if locator is not None:
            return Path(locator.get_cache_path())
    return None


def refresh_stale_kernels(folder: str | Path, below: tuple[str | Path, ...] = ()) -> int:
    """Drop the cached kernels of the package in ``folder`` that were cached before a change of its
    kernel modules or of those of the packages in ``below`` (the packages its kernels call);
    returns the number of cache files removed.

    Each kernel module's cache folder keeps the digest its kernels were cached for beside them
    (``<module>.digest``); where it differs, the module's index and data files (``<module>.*.nbi``
    and ``.nbc``) go, and the new digest is written.
    """
    folder = Path(folder)
    digest = hashlib.sha256("".join(kernel_digest(f) for f in (folder, *below)).encode()).hexdigest()
    removed = 0
    for module in _kernel_modules(folder):
        cache = cache_folder(module)
        if cache is None:
            continue
        stamp = cache / f"{module.stem}.digest"
        try:
            if stamp.read_text() == digest:
                continue
        except OSError:  # no digest yet: whatever is cached for the module predates it
            pass
        for stale in (*cache.glob(f"{module.stem}.*.nbi"), *cache.glob(f"{module.stem}.*.nbc")):
            stale.unlink(missing_ok=True)  # (another process may have removed it first)
            removed += 1
        partial = stamp.with_name(f"{stamp.name}.{os.getpid()}")
        partial.write_text(digest)
        os.replace(partial, stamp)  # whole, for another process importing at the same time
    return removed
