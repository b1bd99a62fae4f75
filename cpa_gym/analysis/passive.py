"""Passive self-stability baseline: Monte Carlo of zero-torque runs over speeds and random
initial perturbations, on the compiled batched RK4 (all runs of one speed in one batch).

For each run we record whether it survived to ``t_end`` (no capsize, no constraint
singularity), when it fell, the roll amplitude at the start and end, and an empirical roll
growth rate ``ln(final / initial amplitude) / elapsed time`` (fallen runs count as growing).
Its sign is what the eigenvalue picture predicts: negative inside the self-stable range
(weave < chi_dot < capsize), positive outside. Survival alone is not the same thing: just
below the weave speed perturbations grow into a bounded limit cycle (thesis section 5.1, the
65 rad/s case), so those runs survive without decaying.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np

from ..integrate import DEFAULT_DT, DEFAULT_METHOD, DEFAULT_SUBSTEPS, erk_batch, tableau
from ..model.bicycle import ALPHA, ALPHA_DOT, CHI_DOT, N_STATE, PSI, PSI_DOT, CPABicycle, Status
from ..model.linear import max_real_part

__all__ = ["PassiveResult", "passive_monte_carlo", "passive_runs"]


@dataclasses.dataclass
class PassiveResult:
    """Results of :func:`passive_monte_carlo`. Per-speed arrays have shape (S,), per-run
    arrays (S, n_runs). Angles in rad, times in s, rates in rad/s."""

    chi_dot: np.ndarray
    n_runs: int
    t_end: float
    dt: float
    seed: int | None
    roll_amplitude: float
    steer_amplitude: float
    rate_amplitude: float
    window: float
    # per speed
    survival: np.ndarray  # fraction of runs that survived to t_end
    decay_fraction: np.ndarray  # fraction of runs whose roll amplitude decayed
    median_capsize_time: np.ndarray  # over fallen runs (NaN if none fell)
    median_final_amplitude: np.ndarray  # over survivors (NaN if none survived)
    median_growth_rate: np.ndarray
    max_real_part: np.ndarray  # largest real part of the upright linearisation
    # per run
    alpha0: np.ndarray
    psi0: np.ndarray
    alpha_dot0: np.ndarray
    psi_dot0: np.ndarray
    status: np.ndarray  # integrate.Status codes (0: survived)
    fail_time: np.ndarray  # NaN for survivors
    initial_amplitude: np.ndarray  # max |alpha| over the first `window` s
    final_amplitude: np.ndarray  # max |alpha| over the last `window` s (NaN if fallen)
    growth_rate: np.ndarray  # +inf if fallen

    @property
    def linearly_stable(self) -> np.ndarray:
        """Whether the linearised bicycle is stable at each speed."""
        return self.max_real_part < 0

    def summary_rows(self) -> list[dict]:
        """One summary dict per speed."""
        return [
            {
                "chi_dot": float(c),
                "max_real_part": float(m),
                "survival": float(s),
                "decay_fraction": float(d),
                "median_capsize_time": float(tc),
                "median_final_amplitude": float(fa),
                "median_growth_rate": float(g),
            }
            for c, m, s, d, tc, fa, g in zip(
                self.chi_dot,
                self.max_real_part,
                self.survival,
                self.decay_fraction,
                self.median_capsize_time,
                self.median_final_amplitude,
                self.median_growth_rate,
                strict=False,
            )
        ]

    def as_dict(self, per_run: bool = False) -> dict:
        """The result as JSON-ready values (the per-run arrays only if ``per_run``)."""
        d = {
            k: (v.tolist() if isinstance(v, np.ndarray) else v)
            for k, v in dataclasses.asdict(self).items()
        }
        if not per_run:
            for k in (
                "alpha0",
                "psi0",
                "alpha_dot0",
                "psi_dot0",
                "status",
                "fail_time",
                "initial_amplitude",
                "final_amplitude",
                "growth_rate",
            ):
                d.pop(k)
        return d


def passive_runs(
    bike: CPABicycle,
    states0: np.ndarray,
    t_end: float,
    dt: float = DEFAULT_DT,
    substeps: int = DEFAULT_SUBSTEPS,
    max_roll: float = math.radians(60.0),
    min_margin: float = 0.05,
    method: str = DEFAULT_METHOD,
):
    """Integrate the zero-torque runs ``states0`` (N, 10) together until ``t_end``.

    Returns (roll history (n_steps + 1, N) with NaN after a fall, status (N,), fail_time (N,)
    with NaN for survivors)."""
    S = np.ascontiguousarray(states0, dtype=np.float64).copy()
    N = S.shape[0]
    n_steps = int(round(t_end / dt))
    tb = tableau(method)
    T = np.zeros((N, 2))
    out = np.empty_like(S)
    st = np.zeros(N, dtype=np.int64)
    status = np.zeros(N, dtype=np.int64)
    fail_time = np.full(N, np.nan)
    roll = np.full((n_steps + 1, N), np.nan)
    roll[0] = S[:, ALPHA]
    active = np.arange(N)
    for k in range(1, n_steps + 1):
        if active.size == 0:
            break
        if active.size == N:
            erk_batch(S, T, bike.p, tb.A, tb.b, dt, substeps, max_roll, min_margin, out, st)
            S, out = out, S
            ok = st == Status.OK
            if not ok.all():
                bad = np.flatnonzero(~ok)
                status[bad] = st[bad]
                fail_time[bad] = k * dt
                active = np.flatnonzero(ok)
            roll[k, active] = S[active, ALPHA]
        else:
            sta = _step_subset(S, active, T, bike.p, tb, dt, substeps, max_roll, min_margin)
            ok = sta == Status.OK
            bad = active[~ok]
            status[bad] = sta[~ok]
            fail_time[bad] = k * dt
            active = active[ok]
            roll[k, active] = S[active, ALPHA]
    return roll, status, fail_time


def _step_subset(S, active, T, p, tb, dt, substeps, max_roll, min_margin):
    """Advance the rows ``active`` of ``S`` by one control period in place (zero torques
    ``T``); their statuses."""
    sa = np.ascontiguousarray(S[active])
    oa = np.empty_like(sa)
    sta = np.zeros(active.size, dtype=np.int64)
    erk_batch(sa, T[: active.size], p, tb.A, tb.b, dt, substeps, max_roll, min_margin, oa, sta)
    S[active] = oa
    return sta


def _amplitudes(roll, st, nw, dt):
    """(initial amplitude, final amplitude, growth rate) per run of one speed's roll
    histories: the largest |roll| over the first and the last ``nw`` steps, and the rate of
    the log of their ratio (inf for a run that fell)."""
    n_runs = roll.shape[1]
    fin_amp, growth = np.full(n_runs, np.nan), np.full(n_runs, np.nan)
    init_amp = np.nanmax(np.abs(roll[: nw + 1]), axis=0)
    alive = st == Status.OK
    fin_amp[alive] = np.max(np.abs(roll[-nw - 1 :, alive]), axis=0)
    elapsed = (roll.shape[0] - 1 - nw) * dt
    with np.errstate(divide="ignore"):
        growth[alive] = np.log(fin_amp[alive] / init_amp[alive]) / elapsed
    growth[~alive] = np.inf
    return init_amp, fin_amp, growth


def _medians(*arrays):
    """Medians over the runs (axis 1) ignoring NaN; NaN for a row with none."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows give NaN medians
        return tuple(np.nanmedian(a, axis=1) for a in arrays)


def passive_monte_carlo(
    bike: CPABicycle,
    chi_dots,
    n_runs: int = 200,
    roll_amplitude: float = math.radians(2.0),
    steer_amplitude: float = math.radians(2.0),
    rate_amplitude: float = 0.0,
    t_end: float = 10.0,
    dt: float = DEFAULT_DT,
    substeps: int = DEFAULT_SUBSTEPS,
    window: float = 1.0,
    seed: int | None = 0,
    rng: np.random.Generator | None = None,
    progress: bool = False,
) -> PassiveResult:
    """Zero-torque Monte Carlo over ``chi_dots`` (rad/s).

    Each run starts upright-running at chi_dot with alpha0, psi0 uniform in +-roll_amplitude,
    +-steer_amplitude and (alpha_dot0, psi_dot0) uniform in +-rate_amplitude, and runs for
    ``t_end`` s (capsize at |alpha| = 60 deg, singular at constraint margin 0.05, as
    ``integrate.simulate``). The same perturbations are used at every speed (common random
    numbers), drawn from ``rng`` or ``np.random.default_rng(seed)``.
    """
    chi_dots = np.asarray(chi_dots, dtype=float).ravel()
    _check_monte_carlo(n_runs, t_end, window)
    user_rng = rng is not None
    if rng is None:
        rng = np.random.default_rng(seed)
    a0, p0, ad0, pd0 = _perturbations(rng, n_runs, roll_amplitude, steer_amplitude, rate_amplitude)
    status, fail_time, init_amp, fin_amp, growth = _runs_by_speed(
        bike, chi_dots, n_runs, (a0, p0, ad0, pd0), t_end, dt, substeps, window, progress
    )
    fell = status != Status.OK
    med_tc, med_fa = _medians(np.where(fell, fail_time, np.nan), fin_amp)
    return PassiveResult(
        chi_dot=chi_dots,
        n_runs=n_runs,
        t_end=float(t_end),
        dt=float(dt),
        seed=None if user_rng else seed,
        roll_amplitude=float(roll_amplitude),
        steer_amplitude=float(steer_amplitude),
        rate_amplitude=float(rate_amplitude),
        window=float(window),
        survival=1.0 - fell.mean(axis=1),
        decay_fraction=(growth < 0).mean(axis=1),
        median_capsize_time=med_tc,
        median_final_amplitude=med_fa,
        median_growth_rate=np.median(growth, axis=1),
        max_real_part=np.array([max_real_part(bike, c) for c in chi_dots]),
        alpha0=np.tile(a0, (chi_dots.size, 1)),
        psi0=np.tile(p0, (chi_dots.size, 1)),
        alpha_dot0=np.tile(ad0, (chi_dots.size, 1)),
        psi_dot0=np.tile(pd0, (chi_dots.size, 1)),
        status=status,
        fail_time=fail_time,
        initial_amplitude=init_amp,
        final_amplitude=fin_amp,
        growth_rate=growth,
    )


def _check_monte_carlo(n_runs, t_end, window):
    if n_runs < 1:
        raise ValueError("n_runs must be >= 1")
    if not (t_end > 2 * window > 0):
        raise ValueError("need t_end > 2 * window > 0")


def _perturbations(rng, n_runs, roll_amplitude, steer_amplitude, rate_amplitude):
    """(alpha0, psi0, alpha_dot0, psi_dot0) of the runs, each (n_runs,), in this order."""
    a0 = rng.uniform(-roll_amplitude, roll_amplitude, n_runs)
    p0 = rng.uniform(-steer_amplitude, steer_amplitude, n_runs)
    ad0 = rng.uniform(-rate_amplitude, rate_amplitude, n_runs)
    pd0 = rng.uniform(-rate_amplitude, rate_amplitude, n_runs)
    return a0, p0, ad0, pd0


def _runs_by_speed(bike, chi_dots, n_runs, perturbations, t_end, dt, substeps, window, progress):
    """The runs from ``perturbations`` at every speed: (status, fail time, initial and final
    amplitude over ``window`` s, growth rate), each (speeds, n_runs)."""
    a0, p0, ad0, pd0 = perturbations
    S_ = chi_dots.size
    nw = max(1, int(round(window / dt)))
    shape = (S_, n_runs)
    status = np.zeros(shape, dtype=np.int64)
    fail_time, init_amp, fin_amp, growth = (np.full(shape, np.nan) for _ in range(4))
    it = range(S_)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="passive Monte Carlo", unit="speed")
    for i in it:
        X0 = np.zeros((n_runs, N_STATE))
        X0[:, ALPHA], X0[:, PSI], X0[:, ALPHA_DOT], X0[:, PSI_DOT] = a0, p0, ad0, pd0
        X0[:, CHI_DOT] = chi_dots[i]
        roll, st, tf = passive_runs(bike, X0, t_end, dt, substeps)
        status[i], fail_time[i] = st, tf
        init_amp[i], fin_amp[i], growth[i] = _amplitudes(roll, st, nw, dt)
    return status, fail_time, init_amp, fin_amp, growth
