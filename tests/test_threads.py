"""Threaded batched steps: same bits as one thread, safe across Python threads and forks,
and a clear fallback without numba's tbb layer."""

import hashlib
import multiprocessing as mp
import threading

import numpy as np
import pytest

from cpa_gym import threads
from cpa_gym.envs import CPABicycleVectorEnv

N = 2 * threads.MIN_ENVS_PER_THREAD + 3  # several blocks per thread, a partial last one
STEPS = 40


def _digest(num_threads, seed=0, n=N, steps=STEPS):
    venv = CPABicycleVectorEnv(n, num_threads=num_threads)
    rng = np.random.default_rng(seed)
    h = hashlib.sha256()
    obs, _ = venv.reset(seed=seed)
    h.update(obs.tobytes())
    for _ in range(steps):
        obs, rew, term, trunc, info = venv.step(rng.uniform(-1, 1, (n, 2)))
        for a in (obs, rew, term, trunc, info["state"]):
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


needs_tbb = pytest.mark.skipif(
    not threads.tbb_available(), reason="numba's tbb threading layer is not available"
)


@needs_tbb
def test_threaded_vector_env_gives_the_same_bits_as_one_thread():
    assert CPABicycleVectorEnv(N, num_threads=2)._core.num_threads == 2
    assert _digest(2) == _digest(1)


@needs_tbb
def test_two_python_threads_stepping_threaded_envs_at_once():
    expected = {s: _digest(1, seed=s) for s in (1, 2)}
    got, errors = {}, []

    def run(s):
        try:
            got[s] = _digest(2, seed=s)
        except Exception as e:  # pragma: no cover - reported below
            errors.append(e)

    ts = [threading.Thread(target=run, args=(s,)) for s in (1, 2)]
    for t in ts:
        t.start()
    for t in ts:
        t.join(timeout=300)
    assert not any(t.is_alive() for t in ts), "a stepping thread deadlocked"
    assert not errors, errors
    assert got == expected


def _child(seed):
    return _digest(2, seed=seed)


@needs_tbb
def test_forked_workers_after_the_parent_used_threads():
    """The parent runs threaded steps (tbb's workers exist), then forks workers that run
    threaded vector envs themselves, as SubprocVecEnv/AsyncVectorEnv workers would."""
    parent = _digest(2, seed=3)
    ctx = mp.get_context("fork")
    with ctx.Pool(2) as pool:
        res = pool.map_async(_child, [3, 4])
        out = res.get(timeout=300)
    assert out[0] == parent
    assert out[1] == _digest(1, seed=4)


def test_default_threads_follow_the_batch_size():
    if threads.tbb_available():
        assert threads.resolve(None, 1) == 1
        assert threads.resolve(None, threads.MIN_ENVS_PER_THREAD - 1) == 1
        assert 1 <= threads.resolve(None, 10_000) <= threads.numba.config.NUMBA_NUM_THREADS
    assert threads.resolve(1, 10_000) == 1


@pytest.mark.parametrize(
    "bad, err",
    [
        (0, ValueError),
        (-2, ValueError),
        (1.5, TypeError),
        (True, TypeError),
        ("2", TypeError),
        (10**6, ValueError),
    ],
)
def test_bad_thread_counts_are_named(bad, err):
    with pytest.raises(err, match="num_threads"):
        CPABicycleVectorEnv(4, num_threads=bad)


def test_without_tbb_a_thread_request_warns_and_runs_on_one_thread(monkeypatch):
    monkeypatch.setitem(threads._status, "tbb", False)
    monkeypatch.setitem(threads._status, "why", "libtbb.so.12 not found (test)")
    assert threads.resolve(None, 10_000) == 1
    with pytest.warns(RuntimeWarning, match="tbb"):
        venv = CPABicycleVectorEnv(N, num_threads=2)
    assert venv._core.num_threads == 1
    venv.reset(seed=0)
    venv.step(np.zeros((N, 2)))
