"""The committed kernel is what the derivation generates, and the derivation's kinematic
claims hold."""

import numpy as np
import pytest

sympy = pytest.importorskip("sympy")

from cpa_gym.model import codegen, derive, symbols  # noqa: E402


def _numeric(expr, vals):
    return float(sympy.sympify(expr).xreplace(vals).evalf())


def _random_values(rng):
    from cpa_gym import BicycleParameters

    vals = {
        symbols.P[n]: v
        for n, v in zip(
            symbols.PARAMETERS, BicycleParameters.thesis().numeric_vector(), strict=False
        )
    }
    for s in (
        symbols.al,
        symbols.ps,
        symbols.chi,
        symbols.vf,
        symbols.vl,
        symbols.thd,
        symbols.chifd,
        symbols.ald,
        symbols.psd,
        symbols.chid,
    ):
        vals[s] = rng.uniform(-1, 1)
    return vals


def test_rear_constraints_do_not_involve_yaw_or_front_spin_and_vertical_slip_vanishes():
    K = derive.kinematics()
    sol, info = derive.constraints(K)
    rng = np.random.default_rng(0)
    for _ in range(5):
        vals = _random_values(rng)
        for i in range(2):
            for j in (2, 3):
                assert _numeric(info["A"][i, j], vals) == pytest.approx(0, abs=1e-14)
        assert _numeric(info["rear"][2], vals) == pytest.approx(0, abs=1e-14)
        assert _numeric(info["front"][2], vals) == pytest.approx(0, abs=1e-14)
        # The solved dependent velocities make all four horizontal slips vanish.
        on = {**vals, **{k: _numeric(v, vals) for k, v in sol.items()}}
        for comp in (info["rear"][0], info["rear"][1], info["front"][0], info["front"][1]):
            assert _numeric(comp, on) == pytest.approx(0, abs=1e-12)


@pytest.mark.slow(minutes=10)
def test_committed_kernel_matches_derivation():
    """Regenerating from first principles gives the committed files, the scalar kernel, the lane
    kernels and the CasADi form, byte for byte (takes a few minutes: one full symbolic
    derivation)."""
    sources = derive.generate_sources()
    assert set(sources) == {codegen.KERNEL_PATH, codegen.LANES_PATH, codegen.CASADI_PATH}
    for path, src in sources.items():
        assert path.read_text() == src, (
            f"cpa_gym/model/{path.name} is stale: run `python -m cpa_gym.model.derive`"
        )
