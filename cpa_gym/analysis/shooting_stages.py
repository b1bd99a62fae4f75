"""The per-stage functions of the lifted shooting NLP (``cpa_gym.analysis.shooting``): the
stage residual M(z) a - f(z, u), the two constraint-margin terms and the yaw rate of one stage,
with their dense Jacobians and Hessian lower triangles, built symbolically in CasADi and
compiled to C once per machine (cached by the hash of the code, in ``CPA_GYM_CACHE`` or
``~/.cache/cpa_gym``; without a compiler CasADi's virtual machine evaluates the same functions).
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from ..model import _kernel_casadi as _k
from ..model.bicycle import margin_terms_of_trig

__all__ = [
    "StageFunctions",
    "stage_functions",
    "grip_functions",
    "grip_push_functions",
    "grip_constants",
    "push_functions",
    "N_RIDE",
    "N_U",
    "N_ACC",
    "N_LOCAL",
    "N_GRIP",
]

N_RIDE, N_U, N_ACC = 5, 2, 3
N_LOCAL = N_RIDE + N_U + N_ACC  # variables of one stage residual: Z, U, a
_TRIL = [(a, b) for a in range(N_LOCAL) for b in range(a + 1)]
_TRIL_RIDE = [(a, b) for a in range(N_RIDE) for b in range(a + 1)]


def _yaw_rate(z, p, m):
    """theta_dot of ride state z (5): the heading rate the no-slip constraints imply."""
    al, ps, ad, pd, cd = (z[i] for i in range(N_RIDE))
    return _k.dependent(m.sin(al), m.cos(al), m.sin(ps), m.cos(ps), ad, pd, cd, p, m)[0]


def _residual(w, p, m):
    """M(z) a - f(z, u) for w = (z (5 ride states), u (2 torques), a (3 accelerations))."""
    al, ps, ad, pd, cd = (w[i] for i in range(N_RIDE))
    Ts, Tr = w[5], w[6]
    a0, a1, a2 = w[7], w[8], w[9]
    M00, M01, M02, M11, M12, M22, f0, f1, f2 = _k.mass_forcing(
        m.sin(al), m.cos(al), m.sin(ps), m.cos(ps), ad, pd, cd, Ts, Tr, p, m
    )
    return (
        M00 * a0 + M01 * a1 + M02 * a2 - f0,
        M01 * a0 + M11 * a1 + M12 * a2 - f1,
        M02 * a0 + M12 * a1 + M22 * a2 - f2,
    )


#: Rows of one stage's friction block: the rear and front cones, then both normal forces.
N_GRIP = 4


def _grip(w, p, c, m, push=None):
    """The friction block of one stage for w = (z, u, a) and c = (mu^2, 1 / weight): each
    wheel's cone (mu^2 N^2 - H^2) / weight^2 (>= 0 where the wheel does not slip), then
    each normal force N / weight (> 0 where it stays on the ground); H the horizontal
    force, from the derivation's contact forces at the stage's rates and accelerations,
    plus, on a stage with a lateral ``push`` (N), the push's own share of them."""
    al, ps, ad, pd, cd = (w[i] for i in range(N_RIDE))
    a0, a1, a2 = w[7], w[8], w[9]
    sa, ca, sp, cp = m.sin(al), m.cos(al), m.sin(ps), m.cos(ps)
    F = list(_k.contact_forces(sa, ca, sp, cp, ad, pd, cd, a0, a1, a2, p, m))
    if push is not None:
        share = _k.push_forces(sa, ca, sp, cp, p, m)[3:]
        F = [F[k] + push * share[k] for k in range(6)]
    mu2, iw = c[0], c[1]
    cones = [
        (mu2 * F[3 * k + 2] ** 2 - F[3 * k] ** 2 - F[3 * k + 1] ** 2) * iw * iw for k in (0, 1)
    ]
    return (*cones, F[2] * iw, F[5] * iw)


def grip_constants(p, friction: float) -> list[float]:
    """(mu^2, 1 / weight): the constants ``c`` of the friction block for the parameter vector
    ``p`` and coefficient ``friction``; the weight is the normal forces' sum standing upright
    at rest."""
    F = _k.contact_forces(0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, p, math)
    return [float(friction) ** 2, 1.0 / float(F[2] + F[5])]


class StageFunctions:
    """``res`` (w (10,), p) -> r (3,), ``jac`` -> dr/dw (3, 10) dense, ``hess`` (w, mu (3,),
    p) -> the 55 lower-triangle entries of d2(mu . r)/dw2 in ``_TRIL`` order; ``margin``
    (alpha, psi, sin lam) -> both margin terms, ``margin_jac`` (2, 2), ``margin_hess``
    (alpha, psi, mu (2,), sin lam) -> (aa, pa, pp); ``yaw`` (z (5,), p) -> theta_dot,
    ``yaw_jac`` (1, 5), ``yaw_hess`` (z, mu, p) -> the 15 lower-triangle entries of
    d2(mu theta_dot)/dz2. ``grip_functions``' are ``grip`` (w, p, c (2,)) -> the N_GRIP
    rows of ``_grip``, ``grip_jac`` (4, 10), ``grip_hess`` (w, nu (4,), p, c) -> the 55
    lower-triangle entries. ``compiled`` says whether C code runs them."""

    def __init__(self, funcs: dict, compiled: bool):
        self.__dict__.update(funcs)
        self.compiled = compiled


def _symbolic_functions():
    import casadi

    w = casadi.SX.sym("w", N_LOCAL)
    p = casadi.SX.sym("p", len(_k.PARAMETERS))
    mu = casadi.SX.sym("mu", 3)
    r = casadi.vertcat(*_residual(w, p, casadi))
    J = casadi.densify(casadi.jacobian(r, w))
    H = casadi.hessian(casadi.dot(mu, r), w)[0]
    h = casadi.vertcat(*[H[a, b] for a, b in _TRIL])
    q = casadi.SX.sym("q", 2)  # alpha, psi
    sl = casadi.SX.sym("sl")
    nu = casadi.SX.sym("nu", 2)
    m = casadi.vertcat(
        *margin_terms_of_trig(
            casadi.sin(q[0]), casadi.cos(q[0]), casadi.sin(q[1]), casadi.cos(q[1]), sl
        )
    )
    Hm = casadi.hessian(casadi.dot(nu, m), q)[0]
    z, mu1 = casadi.SX.sym("z", N_RIDE), casadi.SX.sym("mu1")
    y = _yaw_rate(z, p, casadi)
    Hy = casadi.hessian(mu1 * y, z)[0]
    F = casadi.Function
    return {
        "res": F("cpa_stage_res", [w, p], [r]),
        "jac": F("cpa_stage_jac", [w, p], [J]),
        "hess": F("cpa_stage_hess", [w, mu, p], [h]),
        "margin": F("cpa_margin", [q, sl], [m]),
        "margin_jac": F("cpa_margin_jac", [q, sl], [casadi.densify(casadi.jacobian(m, q))]),
        "margin_hess": F(
            "cpa_margin_hess", [q, nu, sl], [casadi.vertcat(Hm[0, 0], Hm[1, 0], Hm[1, 1])]
        ),
        "yaw": F("cpa_yaw", [z, p], [y]),
        "yaw_jac": F("cpa_yaw_jac", [z, p], [casadi.densify(casadi.jacobian(y, z))]),
        "yaw_hess": F(
            "cpa_yaw_hess", [z, mu1, p], [casadi.vertcat(*[Hy[a, b] for a, b in _TRIL_RIDE])]
        ),
    }


def _grip_symbolic_functions(pushed=False):
    """``grip`` (w, p, c), ``grip_jac``, ``grip_hess`` (w, nu, p, c); ``pushed``: the same
    with the push (N) after w (and nu): (w, f, p, c), (w, nu, f, p, c)."""
    import casadi

    w = casadi.SX.sym("w", N_LOCAL)
    p = casadi.SX.sym("p", len(_k.PARAMETERS))
    c, nu = casadi.SX.sym("c", 2), casadi.SX.sym("nu", N_GRIP)
    f = [casadi.SX.sym("f")] if pushed else []
    gr = casadi.vertcat(*_grip(w, p, c, casadi, *f))
    Hg = casadi.hessian(casadi.dot(nu, gr), w)[0]
    F, tag = casadi.Function, "_push" if pushed else ""
    return {
        "grip": F(f"cpa_grip{tag}", [w, *f, p, c], [gr]),
        "grip_jac": F(
            f"cpa_grip{tag}_jac", [w, *f, p, c], [casadi.densify(casadi.jacobian(gr, w))]
        ),
        "grip_hess": F(
            f"cpa_grip{tag}_hess",
            [w, nu, *f, p, c],
            [casadi.vertcat(*[Hg[a, b] for a, b in _TRIL])],
        ),
    }


def push_functions():
    """The lateral push's generalised force per newton as stage functions (CasADi's virtual
    machine: few stages carry a push): ``push`` (q = (alpha, psi), p) -> Q (3,), ``push_jac``
    (3, 2) dense, ``push_hess`` (q, mu (3,), p) -> (aa, pa, pp) of d2(mu . Q)/dq2."""
    import casadi

    q, p = casadi.SX.sym("q", 2), casadi.SX.sym("p", len(_k.PARAMETERS))
    mu = casadi.SX.sym("mu", 3)
    Q = casadi.vertcat(
        *_k.push_forces(
            casadi.sin(q[0]), casadi.cos(q[0]), casadi.sin(q[1]), casadi.cos(q[1]), p, casadi
        )[:3]
    )
    H = casadi.hessian(casadi.dot(mu, Q), q)[0]
    F = casadi.Function
    return StageFunctions(
        {
            "push": F("cpa_push", [q, p], [Q]),
            "push_jac": F("cpa_push_jac", [q, p], [casadi.densify(casadi.jacobian(Q, q))]),
            "push_hess": F(
                "cpa_push_hess", [q, mu, p], [casadi.vertcat(H[0, 0], H[1, 0], H[1, 1])]
            ),
        },
        compiled=False,
    )


def _cache_dir() -> Path:
    return Path(os.environ.get("CPA_GYM_CACHE") or Path.home() / ".cache" / "cpa_gym")


def _compile(funcs: dict, stem: str = "cpa_stage"):
    """The shared library of ``funcs`` (generated C), compiled once per distinct code;
    None when no C compiler works here."""
    import casadi

    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if cc is None:
        return None
    cg = casadi.CodeGenerator(f"{stem}.c", {"with_header": False})
    for f in funcs.values():
        cg.add(f)
    src = cg.dump()
    key = hashlib.sha256(src.encode()).hexdigest()[:16]
    so = _cache_dir() / f"{stem}_{key}.so"
    if not so.exists():
        so.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory() as d:
            c, tmp = Path(d) / f"{stem}.c", Path(d) / f"{stem}.so"
            c.write_text(src)
            done = subprocess.run(
                [cc, "-O2", "-fPIC", "-shared", str(c), "-o", str(tmp)],
                capture_output=True,
                text=True,
            )
            if done.returncode != 0:
                return None
            os.replace(tmp, so.with_suffix(f".{os.getpid()}.tmp"))
            os.replace(so.with_suffix(f".{os.getpid()}.tmp"), so)
    return {name: casadi.external(f.name(), str(so)) for name, f in funcs.items()}


_FUNCTIONS: dict = {}


def stage_functions(compile: bool = True) -> StageFunctions:
    """The stage functions, compiled C where ``compile`` and a compiler allow."""
    key = ("stage", bool(compile))
    if key not in _FUNCTIONS:
        funcs = _symbolic_functions()
        ext = _compile(funcs) if compile else None
        _FUNCTIONS[key] = StageFunctions(ext or funcs, ext is not None)
    return _FUNCTIONS[key]


def grip_push_functions() -> StageFunctions:
    """The friction block of a pushed stage (``_grip_symbolic_functions(pushed=True)``), on
    CasADi's virtual machine: few stages carry a push."""
    if "grip_push" not in _FUNCTIONS:
        _FUNCTIONS["grip_push"] = StageFunctions(_grip_symbolic_functions(True), False)
    return _FUNCTIONS["grip_push"]


def grip_functions(compile: bool = True) -> StageFunctions:
    """The friction block's functions (``grip``, ``grip_jac``, ``grip_hess``), in a library
    of their own: only an NLP with a friction limit compiles them."""
    key = ("grip", bool(compile))
    if key not in _FUNCTIONS:
        funcs = _grip_symbolic_functions()
        ext = _compile(funcs, "cpa_grip") if compile else None
        _FUNCTIONS[key] = StageFunctions(ext or funcs, ext is not None)
    return _FUNCTIONS[key]
