"""Threads for the batched integrator, only where they are safe.

numba runs ``prange`` loops on one of three threading layers. ``workqueue`` is not
thread-safe (two Python threads stepping two vector envs at once may crash it), ``omp``
(libgomp) is not fork-safe (a ``SubprocVecEnv``/``AsyncVectorEnv`` worker forked after the
parent used it can hang); ``tbb`` is both. So the batched step runs threaded only on
``tbb``; anywhere else it runs on the calling thread, with the same bits.

The ``tbb`` wheel (a dependency of cpa-gym) installs ``libtbb.so.12`` into the environment's
``lib/`` directory, which the dynamic loader does not search inside a virtual environment;
``tbb_available`` loads it from there by path before numba looks for it.
"""

from __future__ import annotations

import ctypes
import glob
import os
import sys
import warnings

import numba

from . import checks

__all__ = ["tbb_available", "resolve", "default_threads", "MIN_ENVS_PER_THREAD"]

#: Below this many environments per thread, a threaded step costs more than it saves
#: (``benchmarks/bench_env.py`` measures the crossover).
MIN_ENVS_PER_THREAD = 64

_status: dict = {}

if "NUMBA_THREADING_LAYER" not in os.environ:
    # Must be chosen before numba launches its first parallel region in this process.
    numba.config.THREADING_LAYER = "tbb"


def _preload_libtbb() -> None:
    prefixes = {sys.prefix, sys.base_prefix, os.path.dirname(os.path.dirname(sys.executable))}
    for prefix in prefixes:
        for lib in sorted(glob.glob(os.path.join(prefix, "lib", "libtbb.so.12*"))):
            try:
                ctypes.CDLL(lib, mode=ctypes.RTLD_GLOBAL)
                return
            except OSError:
                continue


def tbb_available() -> bool:
    """Whether numba's ``tbb`` threading layer can be used in this process (checked once)."""
    if "tbb" not in _status:
        ok, why = False, ""
        try:
            _preload_libtbb()
            from numba.np.ufunc import tbbpool  # noqa: F401  (the layer's extension)

            ok = True
        except (ImportError, OSError) as e:
            why = str(e)
        layer = numba.config.THREADING_LAYER
        if ok and layer not in ("tbb", "safe"):  # "safe" is numba's name for tbb only
            ok, why = False, f"NUMBA_THREADING_LAYER is {layer!r}, not tbb"
        _status["tbb"], _status["why"] = ok, why
    return _status["tbb"]


def default_threads(n_envs: int) -> int:
    """Threads the batched step uses when ``num_threads=None``: every core numba may use
    (``NUMBA_NUM_THREADS``), as long as each gets ``MIN_ENVS_PER_THREAD`` environments and
    tbb is available; otherwise 1."""
    if not tbb_available():
        return 1
    return max(1, min(numba.config.NUMBA_NUM_THREADS, n_envs // MIN_ENVS_PER_THREAD))


def resolve(num_threads, n_envs: int) -> int:
    """The thread count to use for ``num_threads`` (None: ``default_threads``). Asking for
    more than one thread without tbb warns and falls back to 1 (same results, slower)."""
    if num_threads is None:
        return default_threads(n_envs)
    if not checks.is_integer(num_threads):
        raise TypeError(f"num_threads must be a positive integer or None, got {num_threads!r}")
    if num_threads < 1:
        raise ValueError(f"num_threads must be a positive integer or None, got {num_threads}")
    limit = numba.config.NUMBA_NUM_THREADS
    if num_threads > limit:
        raise ValueError(f"num_threads = {num_threads} exceeds numba's NUMBA_NUM_THREADS = {limit}")
    if num_threads > 1 and not tbb_available():
        warnings.warn(
            f"num_threads={num_threads}: numba's tbb threading layer is not "
            f"available ({_status.get('why')}); the other layers are not both "
            "thread- and fork-safe, so the step runs on one thread. Install the "
            "'tbb' package to use threads.",
            RuntimeWarning,
            stacklevel=3,
        )
        return 1
    return int(num_threads)
