"""Steer-torque-only control of the linearised roll/steer system: controllability against
speed, the lowest speed at which steering can balance the bicycle, and LQR gains.

State x = (alpha, psi, alpha_dot, psi_dot) (rad, rad/s), input u = T_s (N m), the linear
model of :func:`cpa_gym.analysis.linear.linearize` about upright running at ``chi_dot``.

What "steering can balance" means
---------------------------------
In the rank sense the CPA bicycle is controllable from the steer torque at every speed we
checked, except at one isolated very low speed (about 0.9 rad/s for the thesis parameters)
where one of the two unstable *real* (capsize-like) modes has a left eigenvector orthogonal
to B: the PBH rank drops there and rises again on both sides. An isolated rank loss is not a
threshold, so it does not answer "how slowly can one still balance?". What does happen as the
speed falls is that the unstable modes become ever harder to reach: the steer torque needed to
catch a lean grows without bound near that speed.

We therefore use a quantitative, weight-free criterion:

* For each speed, take the *minimum-energy stabilising* controller: the LQR with Q = 0 and
  R = 1, i.e. the stabilising solution P of A'P + PA - PBB'P = 0. It is the steer torque
  history of least integral of T_s^2 that brings the bicycle back to upright from x0, and
  it does nothing when the bicycle is self-stable (P = 0). Its cost x0' P x0 is the least
  control energy (N^2 m^2 s) any steer-torque controller needs.
* Apply it to a roll perturbation of ``roll0`` (default 5 deg, other states 0) and take the
  peak |T_s| along the linear closed-loop response: the *minimum balancing torque*
  ``T_min(chi_dot)``.
* ``steer_controllability_limit(bike)`` is the lowest speed chi_c such that
  T_min(chi_dot) <= ``torque_bound`` (default 1 N m) for every chi_dot in [chi_c, chi_max]:
  below chi_c, even the controller that spends the least steer-torque energy needs more than
  the bound to catch a 5 deg lean. (It is a statement about the minimum-energy controller,
  not a proof that no other controller could stay below the bound with a lower peak.) It is
  found on a grid and refined with Brent's method to ``xtol``.

``controllability_sweep`` reports alongside it the Kalman-rank, the condition number of the
normalised controllability matrix, the PBH smallest singular value and the normalised modal
controllability |w^H B| / (|w| |B|) of each unstable mode.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import scipy.linalg as sla

from ..model.bicycle import CPABicycle
from ..model.linear import (
    heading_system,
    min_balancing_torque,
    min_energy_gain,
    steer_controllability_limit,
    steer_system,
)

__all__ = [
    "steer_system",
    "controllability_matrix",
    "kalman_rank",
    "pbh_unstable",
    "modal_controllability",
    "min_energy_gain",
    "min_balancing_torque",
    "steer_controllability_limit",
    "lqr_gain",
    "heading_lqr_gain",
    "controllability_sweep",
    "ControllabilitySweep",
    "DEFAULT_Q",
    "DEFAULT_R",
    "DEFAULT_HEADING_WEIGHT",
]

#: Default LQR weights (Bryson's rule): 1 / (acceptable deviation)^2 with 5 deg roll,
#: 10 deg steer, 1 rad/s roll rate, 2 rad/s steer rate and 1 N m steer torque.
DEFAULT_Q = np.diag([1 / math.radians(5) ** 2, 1 / math.radians(10) ** 2, 1.0, 0.25])
DEFAULT_R = np.array([[1.0]])
#: Weight of the heading error in ``heading_lqr_gain``: 1 / (20 deg)^2, Bryson's rule with a
#: tolerance four times the roll's: heading is the slow outer quantity, and a tight heading
#: weight trades roll for heading at low speed, where roll is what keeps the bicycle up.
DEFAULT_HEADING_WEIGHT = 1 / math.radians(20) ** 2


def controllability_matrix(A, b) -> np.ndarray:
    """The Kalman controllability matrix [b, Ab, ..., A^(n-1) b]."""
    n = A.shape[0]
    cols = [b]
    for _ in range(n - 1):
        cols.append(A @ cols[-1])
    return np.hstack(cols)


def kalman_rank(A, b, rtol: float = 1e-10) -> int:
    """Rank of [b, Ab, A^2b, A^3b] with each column scaled to unit norm (scale-free)."""
    C = controllability_matrix(A, b)
    C = C / np.linalg.norm(C, axis=0)
    s = np.linalg.svd(C, compute_uv=False)
    return int(np.sum(s > rtol * s[0]))


def _normalised_cond(A, b) -> float:
    C = controllability_matrix(A, b)
    C = C / np.linalg.norm(C, axis=0)
    s = np.linalg.svd(C, compute_uv=False)
    return float(s[0] / s[-1]) if s[-1] > 0 else math.inf


def modal_controllability(A, b) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues of A and, for each, |w^H b| / (|w| |b|) with w its left eigenvector:
    0 means that mode cannot be influenced by the steer torque (PBH rank loss)."""
    ev, W = sla.eig(A, left=True, right=False)
    m = np.abs(W.conj().T @ b[:, 0]) / (np.linalg.norm(W, axis=0) * np.linalg.norm(b))
    o = np.lexsort((-ev.imag, -ev.real))
    return ev[o], m[o]


def pbh_unstable(A, b) -> np.ndarray:
    """Smallest singular value of [A - lambda I, b] for each eigenvalue with Re >= 0
    (empty if none): stabilisable iff all are > 0."""
    ev = np.linalg.eigvals(A)
    n = A.shape[0]
    out = [
        np.linalg.svd(np.hstack([A - lam * np.eye(n), b]), compute_uv=False)[-1]
        for lam in ev
        if lam.real >= 0
    ]
    return np.array(out)


def _weights(Q, R) -> tuple[np.ndarray, np.ndarray]:
    """The balance-state weight Q (4x4) and input weight R (1x1), defaults filled in and
    checked (``ValueError`` naming what is wrong)."""
    Q = DEFAULT_Q if Q is None else np.asarray(Q, dtype=float)
    R = DEFAULT_R if R is None else np.atleast_2d(np.asarray(R, dtype=float))
    if Q.shape != (4, 4) or not np.allclose(Q, Q.T) or np.min(np.linalg.eigvalsh(Q)) < 0:
        raise ValueError(f"Q must be a symmetric positive semi-definite 4x4 matrix, got {Q!r}")
    if R.shape != (1, 1) or not R[0, 0] > 0:
        raise ValueError(f"R must be a positive scalar, got {R!r}")
    return Q, R


def _lqr(A, b, Q, R, what: str) -> np.ndarray:
    P = sla.solve_continuous_are(A, b, Q, R)
    K = np.linalg.solve(R, b.T @ P)
    if np.max(np.linalg.eigvals(A - b @ K).real) >= 0:
        raise np.linalg.LinAlgError(f"{what} is not stabilising")
    return K


def lqr_gain(bike: CPABicycle, chi_dot: float, Q=None, R=None) -> np.ndarray:
    """Steer-torque LQR gain K (1x4) for u = T_s = -K x, x = (alpha, psi, alpha_dot, psi_dot),
    about upright running at ``chi_dot`` rad/s (``scipy.linalg.solve_continuous_are``).

    Q: 4x4 (default ``DEFAULT_Q``, Bryson's rule); R: scalar or 1x1 (default 1, i.e.
    1 / (1 N m)^2). Raises ``ValueError`` for bad weights and ``np.linalg.LinAlgError`` if
    the Riccati equation has no stabilising solution."""
    A, b = steer_system(bike, chi_dot)
    Q, R = _weights(Q, R)
    return _lqr(A, b, Q, R, f"LQR at chi_dot = {chi_dot}")


def heading_lqr_gain(
    bike: CPABicycle, chi_dot: float, Q=None, R=None, heading_weight: float = DEFAULT_HEADING_WEIGHT
) -> np.ndarray:
    """Steer-torque LQR gain K (1x5) on the upright linearisation augmented with the heading
    error (``cpa_gym.model.linear.heading_system``): u = T_s = -K (alpha, psi, alpha_dot,
    psi_dot, theta - theta_command). Q (4x4, default ``DEFAULT_Q``) weighs the balance
    states as in ``lqr_gain``, ``heading_weight`` (1/rad^2) the heading error."""
    A, b = heading_system(bike, chi_dot)
    Q4, R = _weights(Q, R)
    if not (math.isfinite(heading_weight) and heading_weight > 0):
        raise ValueError(f"heading_weight must be positive and finite, got {heading_weight!r}")
    Q = np.zeros((5, 5))
    Q[:4, :4] = Q4
    Q[4, 4] = heading_weight
    return _lqr(A, b, Q, R, f"heading LQR at chi_dot = {chi_dot}")


@dataclasses.dataclass
class ControllabilitySweep:
    """Controllability measures of the steer-torque input per rear-wheel rate ``chi_dot``."""

    chi_dot: np.ndarray
    kalman_rank: np.ndarray
    cond: np.ndarray  # condition number of the column-normalised [b Ab A^2b A^3b]
    pbh_min: np.ndarray  # min over unstable modes of sigma_min[A - lambda I, b] (NaN: none)
    modal_min: np.ndarray  # min over unstable modes of |w^H b|/(|w||b|) (NaN: none)
    n_unstable: np.ndarray
    min_torque: np.ndarray  # min_balancing_torque (N m)
    min_torque_steer: np.ndarray  # peak |psi| of that recovery (rad)

    def as_dict(self) -> dict:
        """The sweep as JSON-ready lists."""
        return {k: np.asarray(v).tolist() for k, v in dataclasses.asdict(self).items()}


def controllability_sweep(
    bike: CPABicycle, chi_dots, roll0: float = math.radians(5.0), progress: bool = False
) -> ControllabilitySweep:
    """``ControllabilitySweep`` of ``bike`` at each of ``chi_dots`` (rad/s), with the minimum
    balancing torque from a ``roll0`` lean."""
    chi_dots = np.asarray(chi_dots, dtype=float).ravel()
    n = chi_dots.size
    cols = {
        k: np.full(n, np.nan)
        for k in ("cond", "pbh_min", "modal_min", "min_torque", "min_torque_steer")
    }
    rank = np.zeros(n, dtype=int)
    nun = np.zeros(n, dtype=int)
    it = range(n)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="controllability", unit="speed")
    for i in it:
        A, b = steer_system(bike, chi_dots[i])
        rank[i] = kalman_rank(A, b)
        cols["cond"][i] = _normalised_cond(A, b)
        ev, m = modal_controllability(A, b)
        un = ev.real >= 0
        nun[i] = int(un.sum())
        if un.any():
            cols["pbh_min"][i] = float(np.min(pbh_unstable(A, b)))
            cols["modal_min"][i] = float(np.min(m[un]))
        cols["min_torque"][i], cols["min_torque_steer"][i] = min_balancing_torque(
            bike, chi_dots[i], roll0, return_steer=True
        )
    return ControllabilitySweep(chi_dot=chi_dots, kalman_rank=rank, n_unstable=nun, **cols)
