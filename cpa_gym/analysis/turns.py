"""Steady turns (thesis section 4.3, eqs. 4.8-4.9), their continuation over speed, and the
linearisation about a steady turn.

A steady turn is ``alpha = alpha0``, ``psi = psi0``, ``chi_dot = chi0`` with all other rates of
the reduced coordinates zero: the roll and steer accelerations of the nonlinear model must
vanish there (eqs. 4.8-4.9); the rear-wheel equation (4.7) then holds identically. Upright
straight running ``(0, 0)`` is the trivial member of the family, so the result depends on the
initial guess (the thesis uses the non-trivial branch).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.optimize import root

from ..model.bicycle import CHI_DOT, CPABicycle

__all__ = [
    "SteadyTurnError",
    "steady_turn",
    "steady_turn_state",
    "steady_turn_residual",
    "steady_turn_branch",
    "TurnBranch",
    "turn_kinematics",
    "TurnLinearization",
    "linearize_turn",
    "REDUCED_INDEX",
]

#: Indices in the 10-vector state of the reduced state (alpha, psi, alpha_dot, psi_dot, chi_dot).
REDUCED_INDEX = (4, 5, 7, 8, 9)


class SteadyTurnError(RuntimeError):
    """The steady-turn equations could not be solved to the requested tolerance."""


def steady_turn_state(bike: CPABicycle, chi_dot: float, alpha0: float, psi0: float) -> np.ndarray:
    """The 10-vector state of the (candidate) steady turn (x = y = theta = 0)."""
    return bike.upright_state(chi_dot, alpha=alpha0, psi=psi0)


def steady_turn_residual(bike: CPABicycle, chi_dot: float, z) -> np.ndarray:
    """(alpha_ddot, psi_ddot) at alpha = z[0], psi = z[1], zero roll/steer rates (eqs. 4.8-4.9)."""
    d = bike.state_derivative(steady_turn_state(bike, chi_dot, z[0], z[1]))
    return d[[7, 8]]


def steady_turn(
    bike: CPABicycle, chi_dot: float, guess=(0.5, 0.5), tol: float = 1e-12
) -> tuple[float, float]:
    """Solve eqs. 4.8-4.9 for the steady turn ``(alpha0, psi0)`` (rad) at rear-wheel rate
    ``chi_dot`` (rad/s), starting from ``guess``.

    The root is found with ``scipy.optimize.root`` (MINPACK hybrd) and polished by Newton
    steps until the roll/steer accelerations are below ``tol`` (rad/s^2).

    Raises
    ------
    SteadyTurnError
        if the solver does not converge, leaves the model's domain, or the residual stays
        above ``tol``.
    """
    chi_dot = float(chi_dot)
    if not math.isfinite(chi_dot):
        raise ValueError(f"chi_dot must be finite, got {chi_dot}")
    g = np.asarray(guess, dtype=float)
    if g.shape != (2,) or not np.all(np.isfinite(g)):
        raise ValueError(f"guess must be two finite numbers (alpha0, psi0), got {guess!r}")

    def fun(z):
        try:
            return steady_turn_residual(bike, chi_dot, z)
        except (ValueError, FloatingPointError):
            return np.full(2, 1e6)  # outside the domain: push the solver back

    sol = root(fun, g, method="hybr", options={"xtol": 1e-14})
    z = sol.x
    res = fun(z)
    # Newton polish with a central-difference Jacobian.
    for _ in range(5):
        if np.max(np.abs(res)) < 0.1 * tol:
            break
        J = np.empty((2, 2))
        for j in range(2):
            h = 1e-7 * max(1.0, abs(z[j]))
            e = np.zeros(2)
            e[j] = h
            J[:, j] = (fun(z + e) - fun(z - e)) / (2 * h)
        try:
            z_new = z - np.linalg.solve(J, res)
        except np.linalg.LinAlgError:
            break
        r_new = fun(z_new)
        if np.max(np.abs(r_new)) >= np.max(np.abs(res)):
            break
        z, res = z_new, r_new
    resid = float(np.max(np.abs(res)))
    if not (np.all(np.isfinite(z)) and resid <= tol and abs(z[0]) < 0.5 * math.pi):
        raise SteadyTurnError(
            f"steady turn at chi_dot = {chi_dot:g} rad/s did not converge from guess "
            f"{tuple(float(v) for v in g)}: reached (alpha0, psi0) = ({z[0]:.6g}, {z[1]:.6g}) "
            f"with residual "
            f"{resid:.3g} > {tol:g} ({sol.message.strip()}); try another guess"
        )
    return float(z[0]), float(z[1])


def turn_kinematics(bike: CPABicycle, chi_dot: float, alpha0: float, psi0: float) -> dict:
    """Yaw rate (rad/s), forward speed (m/s), radius of the rear contact's circle (m; signed,
    positive turning left, inf when straight) and the rear-wheel acceleration residual."""
    s = steady_turn_state(bike, chi_dot, alpha0, psi0)
    th_d = float(bike.dependent_velocities(s)[2])
    v = bike.forward_speed(s)
    radius = v / th_d if th_d != 0 else math.inf
    return {
        "yaw_rate": th_d,
        "speed": v,
        "radius": radius,
        "chi_ddot": float(bike.state_derivative(s)[CHI_DOT]),
    }


@dataclasses.dataclass
class TurnBranch:
    """A continued branch of steady turns: arrays over ``chi_dot`` (NaN where not converged)."""

    chi_dot: np.ndarray
    alpha0: np.ndarray
    psi0: np.ndarray
    speed: np.ndarray
    yaw_rate: np.ndarray
    radius: np.ndarray
    converged: np.ndarray
    #: converged to upright straight running (|alpha0|, |psi0| < 1e-9): past the end of the
    #: non-trivial branch, which joins upright running at the capsize speed.
    trivial: np.ndarray

    def as_dict(self) -> dict:
        """The branch as JSON-ready lists."""
        return {k: np.asarray(v).tolist() for k, v in dataclasses.asdict(self).items()}


def steady_turn_branch(
    bike: CPABicycle, chi_dots, guess=(0.5, 0.5), tol: float = 1e-12, progress: bool = False
) -> TurnBranch:
    """Continue the steady-turn solution over ``chi_dots`` (in the given order), each solve
    starting from the previous solution (the first from ``guess``). Speeds at which the solver
    fails are NaN and the next solve restarts from the last converged solution."""
    chi_dots = np.asarray(chi_dots, dtype=float).ravel()
    n = chi_dots.size
    out = {k: np.full(n, np.nan) for k in ("alpha0", "psi0", "speed", "yaw_rate", "radius")}
    ok = np.zeros(n, dtype=bool)
    trivial = np.zeros(n, dtype=bool)
    g = tuple(guess)
    it = range(n)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="steady turns", unit="speed")
    for i in it:
        try:
            a0, p0 = steady_turn(bike, chi_dots[i], g, tol=tol)
        except SteadyTurnError:
            continue
        ok[i] = True
        if abs(a0) < 1e-9 and abs(p0) < 1e-9:
            trivial[i] = True
            a0 = p0 = 0.0
        else:
            g = (a0, p0)
        kin = turn_kinematics(bike, chi_dots[i], a0, p0)
        out["alpha0"][i], out["psi0"][i] = a0, p0
        for k in ("speed", "yaw_rate", "radius"):
            out[k][i] = kin[k]
    return TurnBranch(chi_dot=chi_dots, converged=ok, trivial=trivial, **out)


@dataclasses.dataclass
class TurnLinearization:
    """Linearisation of the reduced nonlinear model about a steady turn.

    ``A`` is the 5x5 Jacobian of d/dt (alpha, psi, alpha_dot, psi_dot, chi_dot). Steady turns
    form a one-parameter family (one per chi_dot), so ``A`` has an eigenvalue 0 whose
    eigenvector is the tangent of the family, ``family_direction`` =
    (d alpha0/d chi0, d psi0/d chi0, 0, 0, 1), normalised. Stability of the turn is decided by
    the other four, ``transverse_eigenvalues`` (the turn is then stable relative to the family:
    perturbed motion settles on a nearby turn at a slightly different speed).
    """

    chi_dot: float
    alpha0: float
    psi0: float
    A: np.ndarray
    eigenvalues: np.ndarray
    neutral_eigenvalue: complex
    family_direction: np.ndarray
    family_residual: float
    transverse_eigenvalues: np.ndarray

    @property
    def stable(self) -> bool:
        """Whether every transverse eigenvalue has a negative real part."""
        return bool(np.all(self.transverse_eigenvalues.real < 0))


def _reduced_rhs(bike, z):
    s = bike.upright_state(z[4], alpha=z[0], psi=z[1], alpha_dot=z[2], psi_dot=z[3])
    return bike.state_derivative(s)[list(REDUCED_INDEX)]


def linearize_turn(
    bike: CPABicycle,
    chi_dot: float,
    turn: tuple[float, float] | None = None,
    guess=(0.5, 0.5),
    h: float = 1e-6,
) -> TurnLinearization:
    """Central-difference Jacobian of the nonlinear model in (alpha, psi, alpha_dot, psi_dot,
    chi_dot) about the steady turn at ``chi_dot`` (solved from ``guess`` unless ``turn`` =
    (alpha0, psi0) is given), with its eigenvalues and the neutral family direction."""
    if turn is None:
        turn = steady_turn(bike, chi_dot, guess)
    a0, p0 = turn
    z0 = np.array([a0, p0, 0.0, 0.0, float(chi_dot)])
    A = np.empty((5, 5))
    for j in range(5):
        hj = h * max(1.0, abs(z0[j]))
        e = np.zeros(5)
        e[j] = hj
        A[:, j] = (_reduced_rhs(bike, z0 + e) - _reduced_rhs(bike, z0 - e)) / (2 * hj)
    ev = np.linalg.eigvals(A)
    ev = ev[np.lexsort((-ev.imag, -ev.real))]
    k = int(np.argmin(np.abs(ev)))
    neutral = complex(ev[k])
    transverse = np.delete(ev, k)
    # Tangent of the family from continuation: d(alpha0, psi0)/d chi0 by central difference.
    dc = 1e-4 * max(1.0, abs(chi_dot))
    ap = np.array(steady_turn(bike, chi_dot + dc, (a0, p0)))
    am = np.array(steady_turn(bike, chi_dot - dc, (a0, p0)))
    d = np.r_[(ap - am) / (2 * dc), 0.0, 0.0, 1.0]
    d /= np.linalg.norm(d)
    fam_res = float(np.linalg.norm(A @ d) / np.linalg.norm(A))
    return TurnLinearization(
        chi_dot=float(chi_dot),
        alpha0=a0,
        psi0=p0,
        A=A,
        eigenvalues=ev,
        neutral_eigenvalue=neutral,
        family_direction=d,
        family_residual=fam_res,
        transverse_eigenvalues=transverse,
    )
