"""A lateral push on the rear frame at its mass centre (derive.push_expressions, the generated
push_forces, cpa_gym.pushing in the integrator, the push keywords and the reset option),
checked against computations that know nothing of its generalised force: Newton-Euler of the
whole bicycle with the push as one more external force, the power F Y . v_G2 at the
application point (both from the sympy reference of tests/test_contact_forces.py), a fine
reference integration, and the environments against the integrator."""

import math

import gymnasium as gym
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from test_contact_forces import _bicycles, _newton_euler, _random_cases, _random_state, _reference

import cpa_gym  # noqa: F401  (registers the ids)
from cpa_gym import CPABicycle
from cpa_gym.envs import CPABicycleEnv, CPABicycleVectorEnv
from cpa_gym.integrate import BLOCK, erk_batch, step_states, tableau
from cpa_gym.model import _kernel, _kernel_casadi
from cpa_gym.model.bicycle import Status


def _push_vector(s, push):
    return push * np.array([-math.sin(s[2]), math.cos(s[2]), 0.0])


@pytest.mark.slow(minutes=2)
def test_newton_euler_with_a_push():
    """Sum F + F_push = M a_G - M g and sum (P_i - G) x F_i + (G2 - G) x F_push = dH_G/dt on
    random states, torques and pushes, both steering axes, drawn bicycles, to 1e-9."""
    rng = np.random.default_rng(17)
    worst_f = worst_m = 0.0
    for bike, s, Ts, Tr, push in _random_cases(rng, 3, 150.0):
        sF, rF, mom, dH, fs, ms = _newton_euler(bike, s, Ts, Tr, push)
        worst_f = max(worst_f, np.max(np.abs(sF - rF)) / fs)
        worst_m = max(worst_m, np.max(np.abs(mom - dH)) / ms)
    print(f"worst relative residual with a push: force {worst_f:.2e}, moment {worst_m:.2e}")
    assert worst_f < 1e-9
    assert worst_m < 1e-9


def _energy_rate(bike, s, Ts, Tr, push, h=2e-3):
    """dE/dt along the motion: an eighth-order central difference of the energy along the
    state derivative (E has no explicit time dependence)."""
    f = bike.state_derivative(s, Ts, Tr, push)
    c = (4 / 5, -1 / 5, 4 / 105, -1 / 280)
    return (
        sum(
            ck * (bike.energy(s + k * h * f) - bike.energy(s - k * h * f))
            for k, ck in enumerate(c, start=1)
        )
        / h
    )


def test_a_push_does_the_work_of_its_force_at_the_rear_frame_centre():
    """dE/dt = Ts psi_dot + Tr chi_dot - nu psi_dot^2 + F_push . v_G2, v_G2 the velocity of
    the rear frame's mass centre from the sympy reference, to 1e-9 of the powers' scale; the
    same balance with the velocity of the whole bicycle's mass centre fails."""
    fG2 = _reference()[6]
    fvG = _reference()[1]
    rng = np.random.default_rng(5)
    worst, wrong = 0.0, math.inf
    for params, axis in _bicycles()[:4]:
        bike = CPABicycle(params.replace(steer_damping=0.1), axis)
        nu = bike.params.steer_damping
        for _ in range(3):
            s = _random_state(rng, bike)
            Ts, Tr = rng.uniform(-3, 3, 2)
            push = float(rng.uniform(-150, 150))
            qd = bike.state_derivative(s, Ts, Tr, push)[:7]
            v2 = np.asarray(fG2(s[:7], qd, list(bike.p)), float).ravel()[3:]
            vG = np.asarray(fvG(s[:7], qd, list(bike.p)), float).ravel()
            Fp = _push_vector(s, push)
            internal = Ts * s[8] + Tr * s[9] - nu * s[8] ** 2
            scale = (
                abs(Ts * s[8]) + abs(Tr * s[9]) + nu * s[8] ** 2 + abs(push) * np.linalg.norm(v2)
            )
            rate = _energy_rate(bike, s, Ts, Tr, push)
            worst = max(worst, abs(rate - internal - Fp @ v2) / scale)
            wrong = min(wrong, abs(rate - internal - Fp @ vG) / scale)
    print(f"power balance: worst {worst:.2e}; with v_G instead of v_G2 at least {wrong:.2e}")
    assert worst < 1e-9
    assert wrong > 1e-6


def test_push_forces_kernels_agree():
    """The scalar and the CasADi-form kernels of push_forces are the same expressions; the
    push's share of the normal forces is zero (it is horizontal)."""
    rng = np.random.default_rng(3)
    for params, axis in _bicycles()[:3]:
        p = CPABicycle(params, axis).p
        for _ in range(5):
            al, ps = rng.uniform(-0.9, 0.9, 2)
            t = (math.sin(al), math.cos(al), math.sin(ps), math.cos(ps))
            a = np.array(_kernel.push_forces(*t, p))
            b = np.array(_kernel_casadi.push_forces(*t, p, math))
            np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13)
            assert a[5] == 0.0 and a[8] == 0.0


def test_the_pushed_accelerations_solve_the_pushed_equations():
    """pushed_accelerations (the unpushed solution plus push times M^-1 Q, M from the
    generated mass_matrix, its own cse) against numpy's solve of M udot = f + push Q with M
    and f from mass_forcing, on random states, torques and pushes of drawn bicycles; and
    mass_matrix against mass_forcing's M."""
    from cpa_gym.model.bicycle import pushed_accelerations

    rng = np.random.default_rng(29)
    for params, axis in _bicycles():
        p = CPABicycle(params, axis).p
        for _ in range(5):
            al, ps = rng.uniform(-0.9, 0.9, 2)
            t = (math.sin(al), math.cos(al), math.sin(ps), math.cos(ps))
            ad, pd, cd, Ts, Tr = rng.uniform(-3, 3, 5)
            push = float(rng.uniform(-150, 150))
            mf = _kernel.mass_forcing(*t, ad, pd, cd, Ts, Tr, p)
            np.testing.assert_allclose(_kernel.mass_matrix(*t, p), mf[:6], rtol=1e-13)
            M00, M01, M02, M11, M12, M22 = mf[:6]
            M = np.array([[M00, M01, M02], [M01, M11, M12], [M02, M12, M22]])
            Q = np.array(_kernel.push_forces(*t, p)[:3])
            want = np.linalg.solve(M, np.array(mf[6:]) + push * Q)
            got = pushed_accelerations(*t, ad, pd, cd, Ts, Tr, push, p)
            np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10 * np.abs(want).max())


def test_the_integrator_with_a_push_matches_a_fine_reference():
    """Ten control steps with a constant push against DOP853 at rtol 1e-12 on the model's own
    derivative with the push."""
    bike = CPABicycle()
    s0 = bike.upright_state(30.0, alpha=0.05, psi=0.02)
    Ts, Tr, push = 0.2, 0.1, 40.0
    s = s0.copy()
    for _ in range(10):
        s, st = step_states(bike.p, s, Ts, Tr, push=push)
        assert st == Status.OK
    ref = solve_ivp(
        lambda t, y: bike.state_derivative(y, Ts, Tr, push),
        (0.0, 0.2),
        s0,
        method="DOP853",
        rtol=1e-12,
        atol=1e-12,
    ).y[:, -1]
    np.testing.assert_allclose(s, ref, rtol=0, atol=1e-9)
    # and the push mattered: without it the roll differs by far more than that
    free = s0.copy()
    for _ in range(10):
        free, _ = step_states(bike.p, free, Ts, Tr)
    assert abs(free[4] - s[4]) > 1e-3


def _batch(S, T, p, push, friction=None):
    tb = tableau("vern8")
    out = np.empty_like(S)
    status = np.zeros(S.shape[0], dtype=np.int64)
    erk_batch(S, T, p, tb.A, tb.b, 0.02, 1, 0.5 * math.pi, 1e-6, out, status, friction, push=push)
    return out, status


def test_unpushed_rows_keep_their_bits_and_rows_stay_independent():
    """Rows without a push get exactly the bits of a call without pushes; a pushed row in a
    batch of 2 blocks gets the bits of a one-row call."""
    bike = CPABicycle()
    rng = np.random.default_rng(0)
    n = BLOCK + 7
    S = np.array(
        [bike.upright_state(rng.uniform(20, 60), alpha=rng.uniform(-0.3, 0.3)) for _ in range(n)]
    )
    T = rng.uniform(-1, 1, (n, 2))
    free, st0 = _batch(S, T, bike.p, None)
    zero, _ = _batch(S, T, bike.p, np.zeros(n))
    assert free.tobytes() == zero.tobytes()
    push = np.zeros(n)
    push[[3, BLOCK + 2]] = (25.0, -60.0)
    pushed, st = _batch(S, T, bike.p, push)
    keep = push == 0.0
    assert pushed[keep].tobytes() == free[keep].tobytes()
    assert all(np.any(pushed[i] != free[i]) for i in np.flatnonzero(~keep))  # the push acts
    for i in np.flatnonzero(~keep):
        one, _ = _batch(S[i : i + 1].copy(), T[i : i + 1].copy(), bike.p, push[i : i + 1])
        assert one.tobytes() == pushed[i : i + 1].tobytes()
    # one bicycle per row: the same bits as the shared parameters
    P = np.tile(bike.p, (n, 1))
    per_row, _ = _batch(S, T, P, push)
    assert per_row.tobytes() == pushed.tobytes()


def test_a_hard_push_makes_the_rear_wheel_slip():
    """The push enters the friction check: on mu = 0.3 a 400 N push slips at once, riding
    the same step without it does not."""
    bike = CPABicycle()
    S = np.array([bike.upright_state(40.0)])
    T = np.zeros((1, 2))
    _, st = _batch(S, T, bike.p, np.array([400.0]), friction=0.3)
    assert st[0] == Status.SLIP
    _, st = _batch(S, T, bike.p, np.array([0.0]), friction=0.3)
    assert st[0] == Status.OK


# ---------------------------------------------------------------------- environments


def test_a_scripted_push_rides_as_the_integrator_with_the_push():
    """The reset option's pulse acts from its time for its duration (info["push"] the force
    of the step just taken), and the episode is, bit for bit, the integrator fed that force
    step by step; the contact forces in info include the push."""
    env = CPABicycleEnv(time_limit=2.0)
    opts = {"push": {"time": 0.2, "force": 30.0, "duration": 0.1}, "alpha": 0.0}
    _, info = env.reset(seed=1, options=opts)
    assert info["push"] == 0.0
    s = info["state"].copy()
    p = env.unwrapped.cfg.p
    bike = CPABicycle()
    action = np.array([0.1, 0.2], dtype=np.float32)
    seen = []
    for k in range(20):
        _, _, term, trunc, info = env.step(action)
        f = 30.0 if 10 <= k < 15 else 0.0
        seen.append(info["push"])
        cfg = env.unwrapped.cfg
        T = np.clip(action.astype(np.float64), -1, 1) * [cfg.max_steer_torque, cfg.max_wheel_torque]
        s, st = step_states(p, s, T[0], T[1], push=f if f else None)
        assert info["state"].tobytes() == s.tobytes(), k
        F = bike.contact_forces(s, T[0], T[1], f)
        np.testing.assert_allclose(info["contact_forces"], F, rtol=1e-12, atol=1e-9)
    assert seen == [0.0] * 10 + [30.0] * 5 + [0.0] * 5


def test_random_pushes_follow_the_keywords():
    """Pulses of push_duration, magnitudes in (0, push_force), both signs, gaps of about
    push_interval on average (over many episodes)."""
    env = CPABicycleEnv(push_force=20.0, push_duration=0.1, push_interval=0.5)
    core = env.unwrapped._core
    runs, mags, gaps = [], [], []
    for seed in range(40):
        env.reset(seed=seed)
        row = core.pushes.forces(0, core.max_steps, core.cfg)
        on = np.flatnonzero(row != 0.0)
        assert on.size
        starts = [on[0]] + [b for a, b in zip(on[:-1], on[1:], strict=False) if b != a + 1]
        ends = [a for a, b in zip(on[:-1], on[1:], strict=False) if b != a + 1] + [on[-1]]
        for a, b in zip(starts, ends, strict=False):
            if b < row.size - 1:
                runs.append(b - a + 1)
            assert np.all(row[a : b + 1] == row[a])
            mags.append(row[a])
        gaps += [b - a - 1 for a, b in zip(ends[:-1], starts[1:], strict=False)]
    assert set(runs) == {5}
    mags = np.array(mags)
    assert np.all(np.abs(mags) <= 20.0) and np.all(mags != 0.0)
    assert 0.4 < np.mean(mags > 0) < 0.6
    assert np.mean(gaps) * 0.02 == pytest.approx(0.5, rel=0.1)


def test_the_vector_env_rows_ride_as_single_envs_with_pushes():
    kw = dict(push_force=40.0, push_interval=0.3, time_limit=1.0)
    venv = CPABicycleVectorEnv(3, **kw)
    venv.reset(seed=10)
    envs = [CPABicycleEnv(**kw) for _ in range(3)]
    for i, e in enumerate(envs):
        e.reset(seed=10 + i)
    rng = np.random.default_rng(0)
    for _ in range(30):
        a = rng.uniform(-0.3, 0.3, (3, 2)).astype(np.float32)
        obs, *_, info = venv.step(a)
        for i, e in enumerate(envs):
            o, *_, inf = e.step(a[i])
            assert o.tobytes() == obs[i].tobytes()
            assert inf["push"] == info["push"][i]


def test_gym_make_with_pushes_passes_the_env_checker():
    from gymnasium.utils.env_checker import check_env

    env = gym.make("CPABicycle-v1", push_force=30.0, push_interval=0.5)
    check_env(env.unwrapped, skip_render_check=True)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"push_force": -1.0}, "push_force"),
        ({"push_force": float("nan")}, "push_force"),
        ({"push_force": "big"}, "push_force"),
        ({"push_duration": 0.0}, "push_duration"),
        ({"push_duration": 0.03}, "whole number of control steps"),
        ({"push_interval": 0.0}, "push_interval"),
        ({"push_interval": float("inf")}, "push_interval"),
    ],
)
def test_bad_push_keywords_fail_clearly(kw, match):
    with pytest.raises((TypeError, ValueError), match=match):
        CPABicycleEnv(**kw)


@pytest.mark.parametrize(
    ("push", "match"),
    [
        (30.0, "must be a dict"),
        ({"time": 1.0, "force": 30.0}, "missing"),
        ({"time": 1.0, "force": 30.0, "duration": 0.1, "sign": 1}, "unknown"),
        ({"time": -1.0, "force": 30.0, "duration": 0.1}, "time"),
        ({"time": 1.01, "force": 30.0, "duration": 0.1}, "whole number"),
        ({"time": 1.0, "force": float("nan"), "duration": 0.1}, "force"),
        ({"time": 1.0, "force": 30.0, "duration": 0.0}, "duration"),
        ({"time": 1e6, "force": 30.0, "duration": 0.1}, "time"),
    ],
)
def test_bad_push_options_fail_clearly_and_change_nothing(push, match):
    env = CPABicycleEnv()
    obs, _ = env.reset(seed=0)
    with pytest.raises((TypeError, ValueError), match=match):
        env.reset(seed=1, options={"push": push})
    o2, *_ = env.step(np.zeros(2, dtype=np.float32))  # the episode goes on
    assert o2.shape == obs.shape


def test_the_realistic_task_has_its_levels_and_rides_as_the_vector_env():
    """CPABicycleRealistic-v1: the full range with the levels of cpa_gym.envs.realistic, and
    its native vector env's rows are, bit for bit, single environments with the same seeds
    (every disturbance on: delay, lag, rate limit, noise, bias, pushes, friction)."""
    from cpa_gym.envs import REALISTIC_ENV_ID
    from cpa_gym.envs.realistic import REALISTIC

    env = gym.make(REALISTIC_ENV_ID)
    cfg = env.unwrapped.cfg
    assert cfg.push_force == REALISTIC["push_force"] and cfg.action_delay == 1
    assert cfg.friction == 0.8 and cfg.heading_task and cfg.has_bias and cfg.has_pushes
    venv = gym.make_vec(REALISTIC_ENV_ID, num_envs=2, vectorization_mode="vector_entry_point")
    opts = {"push": {"time": 0.1, "force": 8.0, "duration": 0.1}}  # one push for certain
    obs, _ = venv.reset(seed=3, options=opts)
    singles = [gym.make(REALISTIC_ENV_ID) for _ in range(2)]
    for i, e in enumerate(singles):
        o, _ = e.reset(seed=3 + i, options=opts)
        assert o.tobytes() == obs[i].tobytes()
    rng = np.random.default_rng(1)
    pushed = 0
    for _ in range(150):
        a = rng.uniform(-0.2, 0.2, (2, 2)).astype(np.float32)
        obs, _, term, trunc, info = venv.step(a)
        for i, e in enumerate(singles):
            o, _, t1, t2, inf = e.step(a[i])
            assert o.tobytes() == obs[i].tobytes() and inf["push"] == info["push"][i]
            pushed += inf["push"] != 0.0
        if np.any(term | trunc):  # up to the first end: the vector env resets next step
            break
    assert pushed >= 10  # both rows rode the scripted pulse (5 steps each) at least
