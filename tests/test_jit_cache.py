"""numba's on-disk cache follows every file of the package, not only the one defining a kernel."""

from __future__ import annotations

import importlib
import os
import pkgutil
import subprocess
import sys
import textwrap

import numba
import pytest

import cpa_gym
from cpa_gym import jit_cache

CALLER = """
import numba
from callee import value

@numba.njit(cache=True)
def caller():
    return value() + 1
"""

RUN = """
import sys
from pathlib import Path
from numba.core import caching
from cpa_gym.jit_cache import PackageCacheLocator

class Here(PackageCacheLocator):
    root = Path(sys.argv[1]).resolve()

if sys.argv[2] == "package":
    caching.CacheImpl._locator_classes.insert(0, Here)
sys.path.insert(0, sys.argv[1])
from caller import caller
print(caller())
"""


def _callee(tmp_path, n):
    (tmp_path / "callee.py").write_text(
        f"import numba\n\n@numba.njit(cache=True)\ndef value():\n    return {n}\n"
    )


def _run(tmp_path, stamp):
    out = subprocess.run(
        [sys.executable, "-c", RUN, str(tmp_path), stamp],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "NUMBA_CACHE_DIR": ""},
    )
    return int(out.stdout.split()[-1])


@pytest.mark.parametrize("stamp", ["package", "file"])
def test_an_edited_callee_recompiles_its_caller(tmp_path, stamp):
    """The caller inlines the callee; after the callee's file changes, numba's own stamp (the
    caller's file alone) loads the caller built from the old callee, the package's does not."""
    (tmp_path / "caller.py").write_text(textwrap.dedent(CALLER))
    _callee(tmp_path, 1)
    assert _run(tmp_path, stamp) == 2
    assert list((tmp_path / "__pycache__").glob("caller.caller-*.nbi"))
    _callee(tmp_path, 10)
    assert _run(tmp_path, stamp) == (11 if stamp == "package" else 2)


def test_the_stamp_follows_content_paths_and_new_files(tmp_path):
    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "b.py").write_text("y = 2\n")
    first = jit_cache.package_stamp(tmp_path)
    os.utime(tmp_path / "a.py", ns=(1, 1))
    assert jit_cache.package_stamp(tmp_path) == first
    (tmp_path / "a.py").write_text("x = 3\n")
    changed = jit_cache.package_stamp(tmp_path)
    assert changed != first
    (tmp_path / "sub" / "b.py").rename(tmp_path / "sub" / "c.py")
    renamed = jit_cache.package_stamp(tmp_path)
    assert renamed != changed
    (tmp_path / "notes.txt").write_text("not source")
    assert jit_cache.package_stamp(tmp_path) == renamed
    (tmp_path / "sub" / "d.py").write_text("")
    assert jit_cache.package_stamp(tmp_path) != renamed


def _cached_kernels():
    for info in pkgutil.walk_packages(cpa_gym.__path__, "cpa_gym."):
        module = importlib.import_module(info.name)
        for obj in vars(module).values():
            if (
                isinstance(obj, numba.core.registry.CPUDispatcher)
                and obj._cache.__class__.__name__ != "NullCache"
            ):
                yield info.name, obj


def test_every_cached_kernel_of_the_package_carries_the_package_stamp():
    kernels = dict(((m, k.__name__), k) for m, k in _cached_kernels())
    assert len(kernels) > 50
    stamp = ("cpa_gym", jit_cache.package_stamp())
    for (module, name), kernel in kernels.items():
        locator = kernel._cache._impl.locator
        assert isinstance(locator, jit_cache.PackageCacheLocator), (module, name)
        assert locator.get_source_stamp() == stamp, (module, name)
