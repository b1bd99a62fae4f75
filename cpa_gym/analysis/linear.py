"""Linearisation about upright straight running, eigenvalues against speed, and the
self-stable speed range (weave and capsize speeds).

The linear model is the exact first-order part of the generated equations of motion, obtained by
complex-step differentiation of the generated kernel (its pure-Python form is plain arithmetic in
sin/cos of roll and steer, so a complex perturbation gives derivatives to machine precision, with no
finite-difference cancellation). Tests check it against an independent central-difference Jacobian
of the nonlinear model. State x = (alpha, psi, alpha_dot, psi_dot), inputs (steer torque, wheel
torque); the rear-wheel rate chi_dot is the speed parameter (forward speed (R + r) chi_dot)."""

from __future__ import annotations

import numpy as np

from ..model.bicycle import CPABicycle
from ..model.linear import eigenvalues, linearize, max_real_part, self_stable_range

__all__ = ["linearize", "eigenvalues", "max_real_part", "self_stable_range", "numerical_jacobian"]


def numerical_jacobian(bike: CPABicycle, chi_dot: float, h: float = 1e-6) -> np.ndarray:
    """Central-difference Jacobian of the nonlinear model's (alpha, psi, alpha_dot, psi_dot)
    derivative about upright running: an independent check of ``linearize``."""
    idx = (4, 5, 7, 8)
    s0 = bike.upright_state(chi_dot)
    A = np.zeros((4, 4))
    for j, k in enumerate(idx):
        sp_, sm = s0.copy(), s0.copy()
        sp_[k] += h
        sm[k] -= h
        d = (bike.state_derivative(sp_) - bike.state_derivative(sm)) / (2 * h)
        A[:, j] = d[list(idx)]
    return A
