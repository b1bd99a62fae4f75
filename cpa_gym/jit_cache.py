"""numba's on-disk cache, keyed on the whole package's source.

numba stamps a cached function with the content hash of the one file that defines it. A
kernel here inlines compiled functions from other files (the integrator calls the generated
model, the friction and push stages), so after an edit or a checkout that changes only one of
those, numba would load machine code built from the old callee. ``PackageCacheLocator``
keeps numba's choice of cache directory and replaces the stamp of every function defined in
``cpa_gym`` by a hash over all of the package's ``.py`` files: any change to the package
recompiles every kernel once.

Importing this module puts the locator first in numba's list; ``cpa_gym/__init__`` imports it
before any kernel is decorated (numba picks a function's locator at decoration). A user's
``NUMBA_CACHE_LOCATOR_CLASSES`` replaces numba's list, and so this one, as numba documents.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from numba.core import caching

__all__ = ["PACKAGE_ROOT", "package_stamp", "PackageCacheLocator", "install"]

#: The directory whose ``.py`` files key the cache.
PACKAGE_ROOT = Path(__file__).resolve().parent

_hashes: dict = {}


def package_stamp(root: Path = PACKAGE_ROOT) -> str:
    """SHA-256 over the relative path and content of every ``.py`` file under ``root``
    (files re-read only when their size or modification time changes)."""
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        st = path.stat()
        key = (str(path), st.st_mtime_ns, st.st_size)
        if key not in _hashes:
            _hashes[key] = hashlib.sha256(path.read_bytes()).digest()
        digest.update(str(path.relative_to(root)).encode() + b"\0" + _hashes[key])
    return digest.hexdigest()


def _inside(py_file: str, root: Path) -> bool:
    try:
        Path(py_file).resolve().relative_to(root)
    except (OSError, ValueError):
        return False
    return True


class PackageCacheLocator(caching._CacheLocator):
    """numba's own locator for the function (same directory, same file names), with the
    package's stamp; functions outside ``cpa_gym`` are left to numba."""

    root = PACKAGE_ROOT

    def __init__(self, inner):
        self._inner = inner

    @classmethod
    def from_function(cls, py_func, py_file):
        """A locator for a function in the package, else None (numba tries its own)."""
        if not _inside(py_file, cls.root):
            return None
        for other in caching.CacheImpl._locator_classes:
            if issubclass(other, PackageCacheLocator):  # numba's own, not another wrapper
                continue
            inner = other.from_function(py_func, py_file)
            if inner is not None:
                return cls(inner)
        return None

    def ensure_cache_path(self):
        """As numba: the directory exists and is writable."""
        self._inner.ensure_cache_path()

    def get_cache_path(self):
        """The directory numba chose for the function."""
        return self._inner.get_cache_path()

    def get_disambiguator(self):
        """As numba: the function's first line number."""
        return self._inner.get_disambiguator()

    def get_source_stamp(self):
        """The package's stamp, not the defining file's."""
        return ("cpa_gym", package_stamp(self.root))


def install() -> None:
    """Put ``PackageCacheLocator`` first in numba's locator list (idempotent)."""
    classes = caching.CacheImpl._locator_classes
    if PackageCacheLocator not in classes:
        classes.insert(0, PackageCacheLocator)


install()
