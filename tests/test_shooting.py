"""cpa_gym.analysis.shooting: the hand-assembled Jacobian and Hessian of the stage-lifted
NLP equal CasADi's automatic derivatives of the same constraints and objective, the
compiled stage functions equal their symbolic originals, and the explicit Runge-Kutta
steps of the environment satisfy the lifted equations, with and without the heading."""

import numpy as np
import pytest

from cpa_gym import BicycleParameters, CPABicycle
from cpa_gym.integrate import step_states, tableau

casadi = pytest.importorskip("casadi")

from cpa_gym.analysis import shooting  # noqa: E402
from cpa_gym.model.bicycle import ALPHA, ALPHA_DOT, CHI_DOT, PSI, PSI_DOT, THETA  # noqa: E402

RIDE = [ALPHA, PSI, ALPHA_DOT, PSI_DOT, CHI_DOT]


def _nlp(draw, n=3, compile=False, heading=False, friction=None, push_steps=0, tau=None):
    rng = np.random.default_rng(draw)
    params = BicycleParameters.thesis() if draw == 0 else BicycleParameters.sample(rng, 0.2)
    bike = CPABicycle(params)
    tb = tableau("vern8")
    nlp = shooting.LiftedShooting(
        bike.p,
        0.02,
        tb.A,
        tb.b,
        n,
        [0.3, 2.0],
        x_weight=[1.0, 2.0, 0.5, 0.1, 1e-2],
        rim=(params.R, params.r),
        compile=compile,
        heading=heading,
        heading_weight=3.0,
        friction=friction,
        push_steps=push_steps,
        actuator_tau=tau,
    )
    return nlp, bike, rng


def _parameter(nlp, x0, ref, theta0=0.4, theta_ref=-0.3, push=37.0):
    return np.r_[
        x0, ref, [theta0, theta_ref] if nlp.layout.heading else [], [push] if nlp.push_steps else []
    ]


@pytest.mark.parametrize(
    "draw, heading, friction, push_steps, tau",
    [
        (0, False, None, 0, None),
        (1, False, None, 0, None),
        (0, True, None, 0, None),
        (1, True, None, 0, None),
        (1, False, 0.6, 0, None),
        (0, True, 0.6, 0, None),
        (0, False, None, 2, None),
        (1, False, 0.6, 3, None),
        (1, False, 0.6, 2, (0.03, 0.05)),
        (0, True, None, 0, (0.02, 0.0)),
    ],
)
def test_assembled_derivatives_equal_casadi_autodiff(draw, heading, friction, push_steps, tau):
    nlp, _, rng = _nlp(draw, heading=heading, friction=friction, push_steps=push_steps, tau=tau)
    L = nlp.layout
    auto_jac = casadi.Function("aj", [nlp.w, nlp.P], [casadi.jacobian(nlp.g, nlp.w)])
    lam_f, lam_g = casadi.MX.sym("lf"), casadi.MX.sym("lg", nlp.n_g)
    lag = lam_f * nlp.f + casadi.dot(lam_g, nlp.g)
    auto_hess = casadi.Function(
        "ah", [nlp.w, nlp.P, lam_f, lam_g], [casadi.triu(casadi.hessian(lag, nlp.w)[0])]
    )
    for _ in range(3):
        w = rng.normal(scale=0.4, size=L.size)
        w[L.X(np.arange(L.n + 1), 4)] = rng.uniform(5, 40)
        x0 = _parameter(nlp, rng.normal(size=5), [0.1, -0.2, 0.0, 0.3, 20.0])
        lg = rng.normal(size=nlp.n_g)
        J = casadi.densify(nlp.jac_g(w, x0)[1])
        J_ref = casadi.densify(auto_jac(w, x0))
        assert float(casadi.norm_inf(J - J_ref)) <= 1e-12 * float(casadi.norm_inf(J_ref))
        H = casadi.densify(nlp.hess_lag(w, x0, 0.7, lg))
        H_ref = casadi.densify(auto_hess(w, x0, 0.7, lg))
        assert float(casadi.norm_inf(H - H_ref)) <= 1e-12 * float(casadi.norm_inf(H_ref))


def _compiled_equals_symbolic(functions, calls, seed):
    """Each compiled function of ``functions(compile)`` gives the bits of its symbolic
    original on 20 random points; ``calls(rng)`` names them with their arguments."""
    compiled, symbolic = functions(True), functions(False)
    if not compiled.compiled:
        pytest.skip("no C compiler here")
    rng = np.random.default_rng(seed)
    for _ in range(20):
        for name, args in calls(rng):
            a = np.array(getattr(compiled, name)(*args))
            b = np.array(getattr(symbolic, name)(*args))
            assert np.array_equal(a, b), name


def test_compiled_stage_functions_equal_the_symbolic_ones():
    p = CPABicycle().p

    def calls(rng):
        w, mu = rng.normal(size=10), rng.normal(size=3)
        return (
            ("res", (w, p)),
            ("jac", (w, p)),
            ("hess", (w, mu, p)),
            ("margin", (w[:2], 0.3)),
            ("margin_jac", (w[:2], 0.3)),
            ("margin_hess", (w[:2], mu[:2], 0.3)),
            ("yaw", (w[:5], p)),
            ("yaw_jac", (w[:5], p)),
            ("yaw_hess", (w[:5], mu[0], p)),
        )

    _compiled_equals_symbolic(shooting.stage_functions, calls, 5)


def test_the_friction_block_is_the_cone_of_the_model_s_contact_forces():
    """At a stage whose accelerations are the model's, the friction rows are each wheel's
    (mu^2 N^2 - H^2) / W^2 and N / W of ``CPABicycle.contact_forces`` (the numba scalar
    kernel: another printing of the derivation than CasADi's), on a pushed stage too."""
    from cpa_gym.model.casadi_model import accelerations

    bike, rng, mu = CPABicycle(), np.random.default_rng(3), 0.7
    nlp = _nlp(0, n=1, friction=mu)[0]
    c = nlp._grip_constants()
    weight = bike.params.total_mass * bike.params.gravity
    assert float(c[1]) == pytest.approx(1.0 / weight, rel=1e-13)
    for _ in range(10):
        z = np.r_[rng.uniform(-0.5, 0.5, 2), rng.normal(size=2), rng.uniform(10, 60)]
        u = rng.uniform(-1, 1, 2)
        tr = [np.sin(z[0]), np.cos(z[0]), np.sin(z[1]), np.cos(z[1])]
        a = np.array(accelerations(*tr, *z[2:], *u, bike.p), dtype=float)
        state = np.zeros(10)
        state[RIDE] = z
        state[THETA] = rng.uniform(-3, 3)
        F = bike.contact_forces(state, *u)
        want = np.r_[
            (mu**2 * F[:, 2] ** 2 - F[:, 0] ** 2 - F[:, 1] ** 2) / weight**2, F[:, 2] / weight
        ]
        got = np.array(nlp.fg.grip(np.r_[z, u, a], bike.p, c)).ravel()
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)
        # a pushed stage: the accelerations and the ground forces with the push's share
        f = rng.uniform(-60.0, 60.0)
        ap = bike.state_derivative(state, *u, push=f)[[ALPHA_DOT, PSI_DOT, CHI_DOT]]
        Fp = bike.contact_forces(state, *u, push=f)
        want = np.r_[
            (mu**2 * Fp[:, 2] ** 2 - Fp[:, 0] ** 2 - Fp[:, 1] ** 2) / weight**2, Fp[:, 2] / weight
        ]
        got = np.array(shooting.grip_push_functions().grip(np.r_[z, u, ap], f, bike.p, c))
        np.testing.assert_allclose(got.ravel(), want, rtol=1e-9, atol=1e-12)
        assert np.abs(Fp[:, 1] - F[:, 1]).max() > 1e-3  # the push does change them


@pytest.mark.slow(minutes=3)
def test_compiled_friction_functions_equal_the_symbolic_ones():
    """Compiling them takes ~3 min once per machine (the library is cached)."""
    p = CPABicycle().p

    def calls(rng):
        w, nu, c = rng.normal(size=10), rng.normal(size=4), np.array([0.49, 0.1])
        return (("grip", (w, p, c)), ("grip_jac", (w, p, c)), ("grip_hess", (w, nu, p, c)))

    _compiled_equals_symbolic(shooting.grip_functions, calls, 6)


@pytest.mark.parametrize(
    "draw, heading, push, tau",
    [
        (0, False, 0, None),
        (2, False, 0, None),
        (0, True, 0, None),
        (2, True, 0, None),
        (2, False, 25.0, None),
        (0, False, 0, (0.03, 0.05)),
        (2, True, 25.0, (0.04, 0.0)),
    ],
)
def test_environment_steps_satisfy_the_lifted_equations(draw, heading, push, tau):
    """Nodes from the environment's own integrator (step_states), stage values from one
    explicit step per node: every equality row (X_0, stages, steps, residuals; the heading
    steps and yaw residuals too; with a lag, its rows, the commands U and the torques it
    applies from zero) vanishes to round-off, so a solution of the NLP is a sequence of
    environment steps, and its headings are the environment's."""
    from cpa_gym.actuation import torque_at

    n = 4
    nlp, bike, rng = _nlp(draw, n, heading=heading, push_steps=2 if push else 0, tau=tau)
    s = bike.upright_state(25.0, alpha=0.3, psi=-0.1, alpha_dot=0.4, psi_dot=-0.2)
    s[THETA] = 2.5
    U = rng.uniform(-1, 1, (n, 2))
    X, theta, T = [s[RIDE]], [s[THETA]], [np.zeros(2)]
    for k in range(n):
        lag = {} if tau is None else {"start_torques": T[-1], "actuator_tau": tau}
        s, status = step_states(bike.p, s, U[k, 0], U[k, 1], push=push if k < 2 else None, **lag)
        assert status == 0
        X.append(s[RIDE])
        theta.append(s[THETA])
        if tau is not None:  # the actuator's own closed form over the step
            T.append([torque_at(T[-1][c], U[k, c], 0.02, tau[c], np.inf) for c in range(2)])
    X = np.array(X)
    Z, A = nlp.stage_values(X, U, push)
    extra = ()
    if heading:
        extra = nlp.heading_values(Z, theta[0])
        assert np.abs(extra[0] - theta).max() <= 1e-13 * abs(theta[0])
    lag = nlp.lag_values(U)
    if tau is not None:
        assert np.abs(lag[0] - np.array(T)).max() <= 1e-15
    w = nlp.layout.pack(X, U, Z, A, *extra, lag=lag)
    g = np.array(nlp.jac_g(w, _parameter(nlp, X[0], np.zeros(5), theta[0], push=push))[0]).ravel()
    scale = np.abs(X).max()
    assert np.abs(g[: nlp.M0]).max() <= 1e-10 * scale
    assert np.abs(g[nlp.Y0 :]).max(initial=0.0) <= 1e-12 * scale
    if push:  # the same steps are not a solution for another push
        g0 = np.array(nlp.jac_g(w, _parameter(nlp, X[0], np.zeros(5), theta[0], push=0.0))[0])
        assert np.abs(g0.ravel()[: nlp.M0]).max() > 1e-3
