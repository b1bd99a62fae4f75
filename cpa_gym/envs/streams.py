"""Counter-based random streams for what an episode needs step by step: the observation noise
and the pulses of the random pushes.

An episode draws one 64-bit key per stream from its generator at reset; every number the
stream gives is then a pure function of (key, counter): SplitMix64's output function applied
to the key's Weyl sequence at that counter (Steele, Lea and Flood, "Fast splittable
pseudorandom number generators", OOPSLA 2014), uniforms in (0, 1) from its top 52 bits, and
normals by Box-Muller. The compiled step computes a step's noise when it needs it and a
pulse when the last one has ended, so a reset costs one draw whatever the time limit, memory
does not grow with the episode, and nothing the episode (or the next one) draws depends on
how long it lasts.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["draw_key", "uniform", "normals", "noise_rows", "pulse", "ObservationNoise"]

_GAMMA = np.uint64(0x9E3779B97F4A7C15)  # the Weyl increment: 2**64 / golden ratio, odd
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S12 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(12)
_ONE = np.uint64(1)
_TWO_PI = 2.0 * math.pi


def draw_key(rng: np.random.Generator) -> int:
    """A stream's key: the generator's next 64-bit output (what ``rng.integers(2**64,
    dtype=np.uint64)`` returns, at a tenth of its cost)."""
    return rng.bit_generator.random_raw()


@njit(cache=True, inline="always")
def _mix(z):
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@njit(cache=True, inline="always")
def uniform(key, c):
    """The stream's uniform number c (a uint64 counter), in the open interval (0, 1)."""
    z = _mix(key + _GAMMA * (c + _ONE))
    # the top 52 bits and a half: exact in a double, so never 0 or 1
    return (float(z >> _S12) + 0.5) * (1.0 / 4503599627370496.0)  # 2**-52


@njit(cache=True, inline="always")
def normals(key, c):
    """Two independent standard normals from the stream's uniforms 2c and 2c + 1
    (Box-Muller)."""
    c2 = c + c
    r = math.sqrt(-2.0 * math.log(uniform(key, c2)))
    t = _TWO_PI * uniform(key, c2 + _ONE)
    return r * math.cos(t), r * math.sin(t)


@njit(cache=True)
def noise_rows(keys, steps, offset, cap, sigma, bias, out):
    """Row i's observation noise at step min(steps[i] + offset, cap): ``sigma`` (n_obs,)
    times standard normals of its stream ``keys[i]`` (step k takes the pairs
    k * ceil(n_obs / 2) onwards, quantity j the cosine (even j) or sine (odd j) one of pair
    j // 2), plus ``bias[i]`` when ``bias`` has rows."""
    n, m = out.shape
    pairs = (m + 1) // 2
    with_bias = bias.shape[0] > 0
    for i in range(n):
        base = np.uint64(min(steps[i] + offset, cap)) * np.uint64(pairs)
        for q in range(pairs):
            z0, z1 = normals(keys[i], base + np.uint64(q))
            j = 2 * q
            out[i, j] = sigma[j] * z0 + (bias[i, j] if with_bias else 0.0)
            if j + 1 < m:
                out[i, j + 1] = sigma[j + 1] * z1 + (bias[i, j + 1] if with_bias else 0.0)


@njit(cache=True)
def pulse(key, m, interval_steps, force):
    """Pulse m of a stream (m = 0, 1, ...): (gap in whole steps >= 1 after the previous
    pulse's end, lateral force). The gap is an exponential of mean ``interval_steps``
    rounded to the step, the magnitude uniform in (0, ``force``), the sign even odds."""
    c = np.uint64(3) * np.uint64(m)
    gap = max(1, int(np.rint(-interval_steps * math.log(uniform(key, c)))))
    magnitude = force * uniform(key, c + _ONE)
    if uniform(key, c + np.uint64(2)) < 0.5:
        magnitude = -magnitude
    return gap, magnitude


class ObservationNoise:
    """What a core's rows add to their observations: white noise from each row's stream
    (``keys``, with ``obs_noise``) and the episode's offsets (``bias``, with ``obs_bias``)."""

    def __init__(self, n: int, cfg):
        m = cfg.n_base_obs
        self.sigma, self.cap = cfg.obs_noise, cfg.max_steps
        self.keys = np.zeros(n, dtype=np.uint64) if cfg.has_noise else None
        self.bias = np.zeros((n, m)) if cfg.has_bias else None
        self._zero, self._out, self._no_bias = np.zeros((n, m)), np.zeros((n, m)), np.zeros((0, m))

    def at(self, steps: np.ndarray, offset: int, rows: slice = slice(None)) -> np.ndarray:
        """What ``rows`` add at their step ``steps`` + ``offset`` (capped at the time limit):
        (rows, n_obs), valid until the next call."""
        if self.keys is None:
            return self._zero[rows] if self.bias is None else self.bias[rows]
        out = self._out[rows]
        bias = self._no_bias if self.bias is None else self.bias[rows]
        noise_rows(self.keys[rows], steps[rows], offset, self.cap, self.sigma, bias, out)
        return out
