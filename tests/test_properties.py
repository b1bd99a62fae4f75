"""Property-based tests (hypothesis): every input either works or raises ValueError/TypeError
naming what was wrong, and no NaN or inf ever reaches an observation, a reward or ``info``.

All tests are derandomized (same examples every run) and keep no example database, so CI is
reproducible.
"""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest
from envref import check_friction_demand
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from cpa_gym import STATE_NAMES, BicycleParameters, CPABicycle
from cpa_gym.envs import RESET_OPTION_KEYS, CPABicycleEnv, CPABicycleVectorEnv

SETTINGS = dict(
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)

THESIS = BicycleParameters.thesis()
FIELDS = [f.name for f in dataclasses.fields(BicycleParameters)]
TUPLE_LEN = {"I_rear_frame": 6, "I_front_frame": 6, "I_rear_wheel": 2}
# Fields that enter the rear-frame pitch (its check names "pitch", not the field).
PITCH_FIELDS = {"caster", "x_rear_frame", "z_rear_frame", "R", "r"}


# --------------------------------------------------------------------------- helpers
def assert_all_finite(x, path="info"):
    """Every number in x (dicts, sequences, arrays, scalars; strings skipped) is finite, but
    a friction demand where a wheel lifts off (``envref.check_friction_demand``)."""
    if isinstance(x, dict):
        for k, v in x.items():
            if k == "friction_demand":  # inf, by definition, where a wheel lifts off
                check_friction_demand(v, x["contact_forces"], f"{path}[{k!r}]")
                continue
            assert_all_finite(v, f"{path}[{k!r}]")
    elif isinstance(x, (str, bytes)) or x is None:
        return
    elif isinstance(x, np.ndarray):
        if x.dtype == object:
            for i, v in enumerate(x.ravel()):
                assert_all_finite(v, f"{path}[{i}]")
        elif x.dtype.kind in "fc":
            assert np.all(np.isfinite(x)), f"{path} is not finite: {x!r}"
        else:
            assert x.dtype.kind in "biuUS", f"{path} has unexpected dtype {x.dtype}"
    elif isinstance(x, (list, tuple)):
        for i, v in enumerate(x):
            assert_all_finite(v, f"{path}[{i}]")
    elif isinstance(x, (bool, np.bool_, int, np.integer)):
        return
    elif isinstance(x, (float, np.floating)):
        assert math.isfinite(x), f"{path} = {x!r} is not finite"
    else:
        raise AssertionError(f"{path} has unexpected type {type(x).__name__}")


def assert_step_ok(env, obs, reward, terminated, truncated, info):
    assert obs.dtype == np.float32 and obs.shape == (8,)
    assert np.all(np.isfinite(obs)), obs
    assert env.observation_space.contains(obs), obs
    assert isinstance(reward, float) and math.isfinite(reward) and 0.0 <= reward <= 1.0
    assert isinstance(terminated, bool) and isinstance(truncated, bool)
    assert_all_finite(info)
    assert info["state"].shape == (10,)
    if terminated or truncated:
        expected = {"capsize", "singular"} if terminated else {"time_limit"}
        assert info.get("reason") in expected, info.get("reason")
    else:
        assert "reason" not in info


def names_one_of(msg: str, names) -> bool:
    return any(re.search(rf"(?<![A-Za-z0-9_]){re.escape(n)}(?![A-Za-z0-9_])", msg) for n in names)


# --------------------------------------------------------------------------- strategies
nasty_floats = st.one_of(
    st.sampled_from(
        [0.0, -0.0, -1.0, math.nan, math.inf, -math.inf, 1e300, -1e300, 1e-300, 5e-324, 1e30]
    ),
    st.floats(allow_nan=True, allow_infinity=True),
)
wrong_types = st.sampled_from(
    ["1.0", None, [1.0], True, False, object(), {"a": 1}, b"1", complex(1.0, 0.0)]
)


@st.composite
def field_value(draw, name):
    """A replacement for one field: a scale of the thesis value, a nasty float or a wrong type
    (for the tuple fields also wrong lengths, wrong entry types and single perturbed entries)."""
    base = getattr(THESIS, name)
    kind = draw(
        st.sampled_from(
            ["scale", "nasty", "type", "entry", "length"]
            if name in TUPLE_LEN
            else ["scale", "nasty", "type"]
        )
    )
    if kind == "type":
        return draw(wrong_types)
    if name not in TUPLE_LEN:
        if kind == "scale":
            return base * draw(st.floats(-3.0, 3.0))
        return draw(
            st.one_of(
                nasty_floats, st.integers(-10, 10), st.just(np.float32(base)), st.just(np.int64(1))
            )
        )
    base = tuple(base)
    if kind == "length":
        n = draw(st.integers(0, 8).filter(lambda k: k != len(base)))
        return tuple(draw(st.floats(0.0, 1.0)) for _ in range(n))
    i = draw(st.integers(0, len(base) - 1))
    new = list(base)
    if kind == "entry":
        new[i] = draw(st.one_of(wrong_types, nasty_floats))
    elif kind == "scale":
        new = [x * draw(st.floats(0.5, 1.5)) for x in base]
    else:
        new[i] = draw(nasty_floats)
    return draw(st.sampled_from([tuple(new), list(new), np.array(new, dtype=object)]))


@st.composite
def perturbed_params(draw, max_fields=3):
    names = draw(st.lists(st.sampled_from(FIELDS), min_size=1, max_size=max_fields, unique=True))
    return {n: draw(field_value(n)) for n in names}


# --------------------------------------------------------------------------- parameters
@settings(max_examples=400, **SETTINGS)
@given(perturbed_params())
@example({"R": 1e300})  # default wheel inertia overflowed (OverflowError)
@example({"r": 1e-234})  # default I_front_wheel underflows to 0
@example({"r": 1e300, "m_front_wheel": 1e300})
def test_parameters_validate_or_name_the_field(changes):
    try:
        p = BicycleParameters(**changes)
    except (ValueError, TypeError) as e:
        allowed = set(changes)
        if allowed & PITCH_FIELDS:
            allowed.add("pitch")
        assert names_one_of(str(e), allowed), (changes, str(e))
        return
    # Valid: every stored number is finite, derived geometry is finite, JSON round trip exact.
    for name in FIELDS:
        v = getattr(p, name)
        for x in v if isinstance(v, tuple) else (v,):
            assert type(x) is float and math.isfinite(x), (name, v)
    vec = p.numeric_vector()
    assert np.all(np.isfinite(vec)), vec
    assert BicycleParameters.from_dict(p.to_dict()) == p


@settings(max_examples=150, **SETTINGS)
@given(
    perturbed_params(max_fields=2),
    st.floats(0.0, 100.0),
    st.floats(-0.5, 0.5),
    st.floats(-0.5, 0.5),
)
def test_valid_parameters_give_a_finite_derivative_or_a_value_error(changes, chi_dot, a, p):
    try:
        params = BicycleParameters(**changes)
    except (ValueError, TypeError):
        assume(False)
    bike = CPABicycle(params)
    s = bike.upright_state(chi_dot, alpha=a, psi=p, alpha_dot=0.3, psi_dot=-0.2)
    try:
        d = bike.state_derivative(s, 0.1, 0.05)
    except ValueError as e:  # absurd magnitudes (1e300 kg) overflow: said loudly
        assert "state" in str(e)
        return
    assert d.shape == (10,) and np.all(np.isfinite(d))


# --------------------------------------------------------------------------- states
state_entry = st.one_of(st.floats(-3.0, 3.0), st.floats(-60.0, 60.0), nasty_floats)
torque = st.one_of(st.floats(-5.0, 5.0), nasty_floats, wrong_types)
STATE_ERROR_NAMES = set(STATE_NAMES) | {"state", "steer_torque", "wheel_torque"}
BIKE = CPABicycle()


@settings(max_examples=600, **SETTINGS)
@given(st.lists(state_entry, min_size=10, max_size=10), torque, torque)
@example([0, 0, 0, 0, 0.1, 0.1, 0, 1e200, 1e200, 1e200], 0.0, 0.0)  # overflowing rates
@example([0, 0, 0, 0, 0.1, 0.1, 0, 1.0, 1.0, 50.0], 1e308, 0.0)  # overflowing torque
def test_state_derivative_is_finite_or_a_value_error(entries, ts, tr):
    s = np.array(entries, dtype=np.float64)
    try:
        d = BIKE.state_derivative(s, ts, tr)
    except (ValueError, TypeError) as e:
        assert names_one_of(str(e), STATE_ERROR_NAMES), (entries, ts, tr, str(e))
        if isinstance(e, TypeError):  # only a non-numeric torque is a TypeError
            assert "torque" in str(e)
        return
    assert d.shape == (10,) and d.dtype == np.float64 and np.all(np.isfinite(d))
    # Succeeding implies the state is in the model's domain.
    BIKE.check_state(s)


@settings(max_examples=150, **SETTINGS)
@given(
    st.one_of(
        st.lists(state_entry, max_size=14).filter(lambda v: len(v) != 10),
        st.lists(st.one_of(wrong_types, state_entry), min_size=10, max_size=10),
        wrong_types,
        st.just(np.zeros((2, 10))),
        st.just(np.zeros((10, 1))),
    )
)
@example("abcdefghij")
@example([object()] * 10)
def test_malformed_states_raise_value_error_naming_the_state(state):
    try:
        d = BIKE.state_derivative(state)
    except ValueError as e:
        assert names_one_of(str(e), STATE_ERROR_NAMES), (state, str(e))
        return
    # Only things numpy reads as ten finite in-domain numbers may pass (e.g. [True, ...]).
    assert d.shape == (10,) and np.all(np.isfinite(d))


@settings(max_examples=100, **SETTINGS)
@given(
    st.lists(st.lists(state_entry, min_size=10, max_size=10), min_size=1, max_size=6),
    st.floats(-5, 5),
)
def test_batch_derivative_agrees_with_single_or_names_the_row(rows, ts):
    S = np.array(rows, dtype=np.float64)
    try:
        D = BIKE.state_derivative_batch(S, ts)
    except ValueError as e:
        k = int(re.search(r"states\[(\d+)\]", str(e)).group(1))
        with pytest.raises(ValueError):
            BIKE.state_derivative(S[k], ts)
        for j in range(k):  # the first bad row is reported
            BIKE.state_derivative(S[j], ts)
        return
    for j in range(len(rows)):
        np.testing.assert_array_equal(D[j], BIKE.state_derivative(S[j], ts))


# --------------------------------------------------------------------------- actions
action_entry = st.one_of(st.floats(-1.0, 1.0), st.floats(-1e3, 1e3), nasty_floats)


@st.composite
def actions(draw):
    kind = draw(st.sampled_from(["array", "array", "list", "dtype", "shape", "type"]))
    if kind == "type":
        return draw(st.one_of(wrong_types, st.floats(), st.just("ab")))
    if kind == "shape":
        shape = draw(st.sampled_from([(), (1,), (3,), (1, 2), (2, 1), (2, 2), (0,)]))
        return np.full(shape, draw(st.floats(-1, 1)))
    a = [draw(action_entry), draw(action_entry)]
    if kind == "list":
        return a
    if kind == "dtype":
        dt = draw(
            st.sampled_from([np.float16, np.float32, np.float64, np.int32, np.int64, np.longdouble])
        )
        with np.errstate(all="ignore"):
            if np.dtype(dt).kind == "i":
                return np.array(
                    [0 if not math.isfinite(x) else int(np.clip(x, -1e9, 1e9)) for x in a], dtype=dt
                )
            return np.array(a, dtype=dt)
    dt = draw(st.sampled_from([np.float32, np.float64]))
    with np.errstate(over="ignore"):
        return np.array(a, dtype=dt)


ENV = CPABicycleEnv()
TWIN = CPABicycleEnv()


@settings(max_examples=400, **SETTINGS)
@given(actions(), st.integers(0, 3))
@example(np.array([0.5, 2.0], dtype=np.float16), 0)  # numba has no float16 (was a crash)
@example(np.array([0.5, -3.0], dtype=np.longdouble), 0)
def test_actions_are_clipped_or_rejected(action, seed):
    ENV.reset(seed=seed)
    TWIN.reset(seed=seed)
    try:
        out = ENV.step(action)
    except (ValueError, TypeError) as e:  # wrong type: TypeError; wrong value: ValueError
        assert "action" in str(e), (action, str(e))
        with np.errstate(all="ignore"):
            try:
                a = np.asarray(action, dtype=np.float64)
            except (TypeError, ValueError):
                return
        assert a.shape != (2,) or not np.all(np.isfinite(a)), (action, str(e))
        return
    assert_step_ok(ENV, *out)
    # Finite actions of shape (2,) act exactly as their clipped float64 value.
    clipped = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    ref = TWIN.step(clipped)
    np.testing.assert_array_equal(out[0], ref[0])
    assert out[1:4] == ref[1:4]
    np.testing.assert_array_equal(out[4]["state"], ref[4]["state"])


@settings(max_examples=150, **SETTINGS)
@given(
    st.one_of(
        st.lists(st.lists(action_entry, min_size=2, max_size=2), min_size=3, max_size=3),
        st.lists(st.lists(action_entry, min_size=2, max_size=2), min_size=1, max_size=5).filter(
            lambda v: len(v) != 3
        ),
        wrong_types,
    )
)
def test_vector_actions_are_clipped_or_rejected(action):
    venv = VENV
    venv.reset(seed=0)
    try:
        obs, rew, term, trunc, info = venv.step(action)
    except (ValueError, TypeError) as e:  # wrong type: TypeError; wrong value: ValueError
        assert "action" in str(e), (action, str(e))
        return
    assert np.all(np.isfinite(obs)) and venv.observation_space.contains(obs)
    assert np.all(np.isfinite(rew)) and np.all((0 <= rew) & (rew <= 1))
    assert_all_finite(info)


VENV = CPABicycleVectorEnv(num_envs=3)


# --------------------------------------------------------------------------- reset options
option_value = st.one_of(
    st.floats(-1.6, 1.6),
    st.floats(-60.0, 60.0),
    st.floats(0.0, 200.0),
    nasty_floats,
    st.integers(-5, 100),
    wrong_types,
    st.just(np.float32(0.1)),
    st.just(np.array(0.1)),
    st.just(np.array([0.1, 0.2])),
)
option_key = st.one_of(
    st.sampled_from(RESET_OPTION_KEYS),
    st.sampled_from(RESET_OPTION_KEYS),
    st.text(max_size=6),
    st.integers(-2, 2),
    st.none(),
    st.sampled_from(["Alpha", "alpha ", "seed", "options"]),
)
OPT_INDEX = {"alpha": 4, "psi": 5, "alpha_dot": 7, "psi_dot": 8, "chi_dot": 9}


def check_option_error(opts, e):
    msg = str(e)
    assert "option" in msg, (opts, msg)
    assert any(repr(k) in msg for k in opts) or "margin" in msg, (opts, msg)


@settings(max_examples=500, **SETTINGS)
@given(
    st.one_of(
        st.dictionaries(option_key, option_value, max_size=4),
        st.none(),
        wrong_types,
        st.just([("alpha", 0.1)]),
    ),
    st.lists(st.lists(st.floats(-2, 2), min_size=2, max_size=2), max_size=8),
)
@example({1: 0.0, "foo": 1.0}, [])  # keys of mixed types
def test_reset_options_work_or_name_the_option(opts, acts):
    env = ENV
    try:
        obs, info = env.reset(seed=1, options=opts)
    except (ValueError, TypeError) as e:  # wrong type: TypeError; wrong value: ValueError
        if isinstance(opts, dict):
            check_option_error(opts, e)
        else:
            assert "options" in str(e), (opts, str(e))
        return
    assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs)
    assert_all_finite(info)
    assert "reason" not in info and info["time"] == 0.0
    for k, v in (opts or {}).items():  # an accepted option is applied exactly
        if k == "target_speed":
            assert info["target_speed"] == float(v)
        else:
            assert info["state"][OPT_INDEX[k]] == float(v)
    for a in acts:
        out = env.step(np.array(a))
        assert_step_ok(env, *out)
        if out[2] or out[3]:
            break


@settings(max_examples=200, **SETTINGS)
@given(
    st.dictionaries(
        st.sampled_from(RESET_OPTION_KEYS + ("beta",)),
        st.one_of(
            option_value,
            st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
            st.lists(st.floats(-0.5, 0.5), min_size=1, max_size=5),
            st.just([0.1, [0.2, 0.3], 0.1]),
            st.just(["a", "b", "c"]),
        ),
        max_size=3,
    )
)
@example({"alpha": [0.1, [0.2, 0.3], 0.1]})
def test_vector_reset_options_work_or_name_the_option(opts):
    venv = VENV
    try:
        obs, info = venv.reset(seed=2, options=opts)
    except (ValueError, TypeError) as e:  # wrong type: TypeError; wrong value: ValueError
        check_option_error(opts, e)
        return
    assert np.all(np.isfinite(obs)) and venv.observation_space.contains(obs)
    assert_all_finite(info)
    for _ in range(3):
        obs, rew, term, trunc, info = venv.step(np.zeros((3, 2)))
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))
        assert_all_finite(info)


# --------------------------------------------------------------------------- env keywords
KEYWORDS = (
    "params",
    "steer_axis",
    "speed_range",
    "init_roll",
    "init_steer",
    "init_roll_rate",
    "init_steer_rate",
    "max_steer_torque",
    "max_wheel_torque",
    "max_roll",
    "min_margin",
    "dt",
    "substeps",
    "obs_noise",
    "time_limit",
)
keyword_value = st.one_of(
    st.floats(-1.0, 2.0),
    st.floats(0.0, 1e3),
    nasty_floats,
    st.integers(-3, 2000),
    wrong_types,
    st.sampled_from(["thesis", "consistent", "appendix", "bogus", ""]),
    st.tuples(st.floats(-1, 6), st.floats(-1, 6)),
    st.lists(st.floats(0, 0.1), max_size=9),
    st.just([1, [2, 3]]),
)


@settings(max_examples=400, **SETTINGS)
@given(
    st.dictionaries(st.sampled_from(KEYWORDS), keyword_value, min_size=1, max_size=3),
    st.lists(st.lists(st.floats(-1, 1), min_size=2, max_size=2), max_size=5),
)
@example({"time_limit": 1e300, "obs_noise": 0.01}, [])  # noise is drawn step by step
@example({"time_limit": 1e308, "dt": 1e-300}, [])  # time_limit / dt overflows
@example({"obs_noise": "abc"}, [])
@example({"obs_noise": [1, [2, 3]]}, [])
@example({"time_limit": 1e300}, [[0.0, 0.0]])  # no noise: a very long episode is fine
def test_env_keywords_work_or_name_the_keyword(kw, acts):
    try:
        env = CPABicycleEnv(**kw)
    except (ValueError, TypeError) as e:  # wrong type: TypeError; wrong value: ValueError
        assert names_one_of(str(e), kw), (kw, str(e))
        return
    obs, info = env.reset(seed=0)
    assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs)
    assert_all_finite(info)
    for a in acts:
        out = env.step(np.array(a))
        assert_step_ok(env, *out)
        if out[2] or out[3]:
            break


# --------------------------------------------------------------------------- whole episodes
@settings(max_examples=60, **SETTINGS)
@given(
    st.fixed_dictionaries(
        {},
        optional={
            "alpha": st.floats(-0.78, 0.78),
            "psi": st.floats(-1.5, 1.5),
            "alpha_dot": st.floats(-19.9, 19.9),
            "psi_dot": st.floats(-49.9, 49.9),
            "chi_dot": st.floats(0.01, 136.0),
            "target_speed": st.floats(1e-3, 8.1),
        },
    ),
    st.integers(0, 2**32 - 1),
)
def test_extreme_starts_never_leak_non_finite_numbers(opts, seed):
    env = ENV
    try:
        obs, info = env.reset(seed=seed, options=opts)
    except ValueError as e:  # start too close to the singularity
        assert "margin" in str(e) and "options" in str(e)
        return
    assert_all_finite(info)
    rng = np.random.default_rng(seed)
    for _ in range(60):
        out = env.step(rng.uniform(-1.5, 1.5, 2))
        assert_step_ok(env, *out)
        if out[2] or out[3]:
            break
