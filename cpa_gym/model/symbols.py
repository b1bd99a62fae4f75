"""The symbols of the derivation (``derive``) and of its code generation (``codegen``): the
parameters, in the order of the kernel's parameter vector, the coordinates, the velocities
and the accelerations."""

from __future__ import annotations

import sympy as sp

from ..params import KERNEL_PARAMETERS

# The parameter symbols, in the order of the kernel's parameter vector: defined by
# cpa_gym.params (the bottom layer), which fills the vector.
PARAMETERS = KERNEL_PARAMETERS
P = {n: sp.Symbol(n, real=True) for n in PARAMETERS}

al, ps, chi = sp.symbols("alpha psi chi", real=True)
thd, chifd, ald, psd, chid = sp.symbols("theta_d chi_f_d alpha_d psi_d chi_d", real=True)
Ts, Tr = sp.symbols("Ts Tr", real=True)
U = (ald, psd, chid)

# The Lagrangian is invariant under rigid motions of the ground plane, so everything is
# written in the heading frame (theta = 0): the rear contact moves with (v_f, v_l), the
# forward and lateral components of (x_d, y_d), and the yaw rate theta_d rotates the whole
# bicycle about the vertical. This keeps theta out of every expression.
vf, vl = sp.symbols("v_f v_l", real=True)
NU = (vf, vl, thd, chifd, ald, psd, chid)  # body velocities, in the order of Q_COORDS
SHAPE = (al, ps)

# Accelerations (alpha_dd, psi_dd, chi_dd): inputs of the contact forces, which are linear in
# them (the kernel's mass_forcing and its solve give them).
ACC = sp.symbols("alpha_dd psi_dd chi_dd", real=True)

# The kernels' trigonometric inputs: sin/cos of roll and steer.
sa, ca, s_p, c_p = sp.symbols("sa ca sp cp", real=True)
