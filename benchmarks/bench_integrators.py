"""Fixed-step integrators for the environments' control step, measured against a tight
reference: accuracy (max error over 2 s episodes) and cost per control step.

The environments hold the torques (T_s, T_r) constant over each control step of dt = 0.02 s
and integrate with a fixed-step explicit Runge-Kutta method (today RK4 with 4 substeps, 16
derivative evaluations). Here every tableau of ``cpa_gym.tableaux`` runs through one generic
compiled control step (stage loop over the tableau arrays) calling the model's compiled
``state_derivative_into``, over 100 control steps from

* moderate starts (roll and steer within +-3 deg, their rates within +-5 deg/s: the env's
  reset ranges) and violent ones (roll 20-30 deg and falling at up to 1 rad/s, steer within
  +-10 deg, steer rate within +-1 rad/s),
* at rear-wheel rates chi_dot in {10, 30, 50, 68} rad/s,
* with zero torque and with random torques |T_s| <= 1 N m, |T_r| <= 0.5 N m redrawn every
  control step,

against ``scipy.integrate.solve_ivp(method="DOP853", rtol=1e-13, atol=1e-13)`` restarted at
every control-step boundary (so the torque steps are resolved exactly) on the same derivative.
A run is compared up to the first control step at which the reference leaves the env's domain
(|alpha| > max_roll or constraint margin < min_margin, the env's defaults 45 deg and 0.25):
the env would end the episode there. The cost is the best of several rounds, per control
step, relative to today's ``cpa_gym.integrate.rk4_step`` with 4 substeps in the same process.

    nice -n 5 python benchmarks/bench_integrators.py            # 8 runs per case and speed
    nice -n 5 python benchmarks/bench_integrators.py --quick    # 2 runs per case and speed

``--quick`` is a smoke test: with 8 runs instead of 32 per case the worst errors come out
lower (vern7's by ~4x), so the README table and the recommendation come from the default.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings

import numpy as np
from numba import njit
from scipy.integrate import solve_ivp

from cpa_gym import CPABicycle
from cpa_gym.model.bicycle import SINGULAR_EPS, state_derivative_into
from cpa_gym.tableaux import TABLEAUX

DT = 0.02
N_STEPS = 100  # 2 s
N = 10  # state size
ALPHA = 4  # roll index
SPEEDS = (10.0, 30.0, 50.0, 68.0)  # chi_dot, rad/s
TARGET = 1e-8  # rad, max roll error with random torques

#: (tableau, substeps) in the table, in order of evaluations per control step.
METHODS = [
    ("cashkarp", 1),
    ("tsit5", 1),
    ("rk4", 2),
    ("vern6", 1),
    ("vern7", 1),
    ("cooper_verner8", 1),
    ("rk4", 3),
    ("tsit5", 2),
    ("dop853", 1),
    ("vern8", 1),
    ("rk4", 4),
]
#: Far more accurate than the reference: what the reference's own error looks like.
REFERENCE_CHECK = ("dop853", 4)
BASELINE = ("rk4", 4)
CASES = [("moderate", "zero"), ("moderate", "random"), ("violent", "zero"), ("violent", "random")]
STATE_COLS = [
    ("psi", 5, "rad"),
    ("alpha_dot", 7, "rad/s"),
    ("psi_dot", 8, "rad/s"),
    ("chi_dot", 9, "rad/s"),
    ("theta", 2, "rad"),
    ("x", 0, "m"),
    ("y", 1, "m"),
]


# --------------------------------------------------------------------------- compiled
@njit(cache=True)
def rk_control_step(state, Ts, Tr, p, dt, substeps, A, b, max_roll, min_margin, out, K, tmp):
    """One control step of ``substeps`` explicit RK steps of the tableau (A, b) with constant
    torques. Returns 0, or 10 + the model's status if a stage evaluation was refused, 3 for a
    non-finite result, 1 past the roll limit; ``out`` then holds the last accepted state."""
    s = b.shape[0]
    h = dt / substeps
    for m in range(N):
        out[m] = state[m]
    for _ in range(substeps):
        for i in range(s):
            for m in range(N):
                tmp[m] = out[m]
            for j in range(i):
                a = A[i, j]
                if a != 0.0:
                    ha = h * a
                    for m in range(N):
                        tmp[m] += ha * K[j, m]
            st = state_derivative_into(tmp, Ts, Tr, p, K[i], min_margin)
            if st != 0:
                return 10 + st
        for m in range(N):
            acc = 0.0
            for i in range(s):
                acc += b[i] * K[i, m]
            tmp[m] = out[m] + h * acc
            if not math.isfinite(tmp[m]):
                return 3
        for m in range(N):
            out[m] = tmp[m]
        if abs(out[ALPHA]) > max_roll:
            return 1
    return 0


@njit(cache=True)
def rk_trajectory(state0, Ts, Tr, p, dt, substeps, A, b, max_roll, min_margin, traj):
    """Control steps k = 0..len(Ts)-1 into traj (len(Ts)+1, 10); returns (steps done, code)."""
    K = np.empty((b.shape[0], N))
    tmp = np.empty(N)
    for m in range(N):
        traj[0, m] = state0[m]
    for k in range(Ts.shape[0]):
        st = rk_control_step(
            traj[k], Ts[k], Tr[k], p, dt, substeps, A, b, max_roll, min_margin, traj[k + 1], K, tmp
        )
        if st != 0:
            return k, st
    return Ts.shape[0], 0


def _production_rk4_trajectory():
    """A compiled loop over today's ``cpa_gym.integrate.rk4_step`` (None if its signature is
    not the one this script knows: the integrator is being rewritten)."""
    try:
        from cpa_gym.integrate import rk4_step
    except ImportError:
        return None

    @njit(cache=False)
    def run(state0, Ts, Tr, p, dt, substeps, max_roll, min_margin, traj):
        for m in range(N):
            traj[0, m] = state0[m]
        for k in range(Ts.shape[0]):
            st = rk4_step(traj[k], Ts[k], Tr[k], p, dt, substeps, max_roll, min_margin, traj[k + 1])
            if st != 0:
                return k
        return Ts.shape[0]

    return run


@njit(cache=True)
def _derivative_loop(states, Ts, Tr, p, out, reps):
    acc = 0.0
    for _ in range(reps):
        for k in range(states.shape[0]):
            state_derivative_into(states[k], Ts[k], Tr[k], p, out, SINGULAR_EPS)
            acc += out[7]
    return acc


# --------------------------------------------------------------------------- runs
def draw_runs(rng, runs_per, bike):
    """Initial states and torque sequences for every (start, torque, speed, run)."""
    out = []
    for start, torque in CASES:
        for chi_dot in SPEEDS:
            for _ in range(runs_per):
                s = np.zeros(N)
                s[9] = chi_dot
                if start == "moderate":
                    s[4], s[5] = rng.uniform(-1, 1, 2) * math.radians(3.0)
                    s[7], s[8] = rng.uniform(-1, 1, 2) * math.radians(5.0)
                else:
                    sign = rng.choice((-1.0, 1.0))
                    s[4] = sign * math.radians(rng.uniform(20.0, 30.0))
                    s[7] = sign * rng.uniform(0.0, 1.0)  # falling further
                    s[5] = math.radians(rng.uniform(-10.0, 10.0))
                    s[8] = rng.uniform(-1.0, 1.0)
                bike.check_state(s)
                if torque == "zero":
                    Ts, Tr = np.zeros(N_STEPS), np.zeros(N_STEPS)
                else:
                    Ts = rng.uniform(-1.0, 1.0, N_STEPS)
                    Tr = rng.uniform(-0.5, 0.5, N_STEPS)
                out.append(dict(start=start, torque=torque, chi_dot=chi_dot, s0=s, Ts=Ts, Tr=Tr))
    return out


def reference(bike, run, max_roll, min_margin, rtol=1e-13):
    """solve_ivp DOP853 restarted every control step; stops where the env would (the first
    state past max_roll or below min_margin is not compared). Returns (n+1, 10)."""
    p, buf = bike.p, np.empty(N)
    traj = [run["s0"].copy()]
    y = run["s0"].copy()
    for k in range(N_STEPS):
        ts, tr = float(run["Ts"][k]), float(run["Tr"][k])

        def rhs(t, x, ts=ts, tr=tr):
            if state_derivative_into(x, ts, tr, p, buf, SINGULAR_EPS) != 0:
                raise FloatingPointError("reference left the model's domain")
            return buf.copy()

        try:
            sol = solve_ivp(rhs, (0.0, DT), y, method="DOP853", rtol=rtol, atol=rtol)
        except FloatingPointError:
            break
        if sol.status != 0:
            break
        y = sol.y[:, -1].copy()
        if abs(y[ALPHA]) > max_roll or bike.constraint_margin(y) < min_margin:
            break
        traj.append(y)
    return np.array(traj)


def method_errors(bike, runs, refs, name, substeps):
    """Per run: max |error| per state over the compared steps (inf if the method faulted
    where the reference did not)."""
    tab = TABLEAUX[name]
    errs = np.empty((len(runs), N))
    traj = np.empty((N_STEPS + 1, N))
    for r, (run, ref) in enumerate(zip(runs, refs, strict=False)):
        n = ref.shape[0] - 1
        if n == 0:
            errs[r] = 0.0
            continue
        # Limits a little wider than the reference's: a method must not stop before it.
        done, _ = rk_trajectory(
            run["s0"],
            run["Ts"][:n],
            run["Tr"][:n],
            bike.p,
            DT,
            substeps,
            tab.A,
            tab.b,
            0.5 * math.pi,
            SINGULAR_EPS,
            traj,
        )
        if done < n:
            errs[r] = np.inf
            continue
        errs[r] = np.max(np.abs(traj[: n + 1] - ref), axis=0)
    return errs


def generic_vs_production(bike, runs, refs):
    """Max |generic rk4 x4 - cpa_gym.integrate.rk4_step x4| over the compared steps: checks
    the generic kernel (None if rk4_step is not callable as this script expects)."""
    prod = _production_rk4_trajectory()
    if prod is None:
        return None
    tab = TABLEAUX["rk4"]
    a, b = np.empty((N_STEPS + 1, N)), np.empty((N_STEPS + 1, N))
    worst = 0.0
    try:
        for run, ref in zip(runs, refs, strict=False):
            n = ref.shape[0] - 1
            if n == 0:
                continue
            d1, _ = rk_trajectory(
                run["s0"],
                run["Ts"][:n],
                run["Tr"][:n],
                bike.p,
                DT,
                4,
                tab.A,
                tab.b,
                0.5 * math.pi,
                SINGULAR_EPS,
                a,
            )
            d2 = prod(
                run["s0"],
                run["Ts"][:n],
                run["Tr"][:n],
                bike.p,
                DT,
                4,
                0.5 * math.pi,
                SINGULAR_EPS,
                b,
            )
            m = min(d1, d2) + 1
            worst = max(worst, float(np.max(np.abs(a[:m] - b[:m]))))
    except Exception:  # the integrator is being rewritten: skip the check
        return None
    return worst


# --------------------------------------------------------------------------- timing
def time_methods(bike, runs, methods, rounds, max_roll, min_margin):
    """Best-of-rounds seconds per control step for each method, the production RK4 and one
    derivative evaluation, interleaved round by round."""
    sel = [r for r in runs if r["start"] == "moderate" and r["torque"] == "random"]
    traj = np.empty((N_STEPS + 1, N))
    prod = _production_rk4_trajectory()
    jobs = {}
    for name, sub in methods:
        tab = TABLEAUX[name]
        jobs[(name, sub)] = lambda run, tab=tab, sub=sub: rk_trajectory(
            run["s0"],
            run["Ts"],
            run["Tr"],
            bike.p,
            DT,
            sub,
            tab.A,
            tab.b,
            max_roll,
            min_margin,
            traj,
        )
    if prod is not None:
        jobs["production"] = lambda run: prod(
            run["s0"], run["Ts"], run["Tr"], bike.p, DT, 4, max_roll, min_margin, traj
        )
    states = np.array([r["s0"] for r in sel])
    Ts = np.array([r["Ts"][0] for r in sel])
    Tr = np.array([r["Tr"][0] for r in sel])
    dbuf = np.empty(N)
    reps = max(1, 20000 // len(sel))
    jobs["derivative"] = lambda run: _derivative_loop(states, Ts, Tr, bike.p, dbuf, reps)
    for key in list(jobs):  # compile / warm up
        try:
            jobs[key](sel[0])
        except Exception:
            if key != "production":  # rk4_step changed under us: time the generic rk4 x4
                raise
            del jobs[key]
    best = {k: np.inf for k in jobs}
    for _ in range(rounds):
        for key, job in jobs.items():
            if key == "derivative":
                t0 = time.perf_counter()
                job(None)
                best[key] = min(best[key], (time.perf_counter() - t0) / (reps * len(sel)))
                continue
            steps = 0
            t0 = time.perf_counter()
            for _rep in range(3):
                for run in sel:
                    out = job(run)
                    steps += out[0] if isinstance(out, tuple) else out
            best[key] = min(best[key], (time.perf_counter() - t0) / steps)
    return best


# --------------------------------------------------------------------------- report
def fmt(e):
    """An error for the tables ("fault" where the method failed)."""
    return "fault" if not np.isfinite(e) else f"{e:.1e}"


def _parser() -> argparse.ArgumentParser:
    """The command line."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--quick",
        action="store_true",
        help="2 runs per case and speed (smoke test: underestimates worst cases)",
    )
    ap.add_argument("--runs", type=int, default=None, help="runs per case and speed (8)")
    ap.add_argument("--rounds", type=int, default=None, help="timing rounds (7; quick 3)")
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument(
        "--max-roll-deg",
        type=float,
        default=45.0,
        help="stop comparing past this roll (env default 45)",
    )
    ap.add_argument(
        "--min-margin",
        type=float,
        default=0.25,
        help="stop comparing below this constraint margin (env default 0.25)",
    )
    return ap


def _print_setup(args, runs_per, rounds, t_ref, compared, case_of, check, timing, base_key, base):
    """What was compared, against what, and the timing baseline."""
    print(
        f"# Fixed-step integrators, dt = {DT} s, {N_STEPS} control steps "
        f"({runs_per} runs x {len(SPEEDS)} speeds x {len(CASES)} cases; seed {args.seed})\n"
    )
    print(
        f"Reference: solve_ivp DOP853 rtol = atol = 1e-13, restarted every control step "
        f"({t_ref:.0f} s). Comparison stops where the reference leaves the env's domain "
        f"(|roll| > {args.max_roll_deg:g} deg or margin < {args.min_margin:g})."
    )
    for c, (start, torque) in enumerate(CASES):
        sel = case_of == c
        print(
            f"- {start}, {torque} torque: {compared[sel].sum()} of "
            f"{sel.sum() * N_STEPS} control steps compared; full 2 s in "
            f"{(compared[sel] == N_STEPS).sum()} of {sel.sum()} runs"
        )
    if check is not None:
        print(
            f"- the generic kernel's rk4 x4 against cpa_gym.integrate.rk4_step x4 over the same "
            f"steps: max |difference| {check:.1e} (rounding only)"
        )
    base_name = (
        "cpa_gym.integrate.rk4_step x4 (today)"
        if base_key == "production"
        else "the generic rk4 x4 (rk4_step not callable)"
    )
    print(
        f"- derivative evaluation: {timing['derivative'] * 1e6:.3f} us; cost column: best "
        f"of {rounds} rounds per control step, ratio to {base_name} = {base * 1e6:.2f} us\n"
    )


def _print_roll_table(methods, errs, case_of, timing, base, base_key) -> list:
    """The roll-error and cost table; its rows (method, evaluations, error per case, time)."""
    hdr = (
        "| method | substeps | evals/step | roll err, moderate, T=0 | moderate, random T | "
        "violent, T=0 | violent, random T | us/step | cost vs rk4 x4 |"
    )
    print(hdr)
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    rows = []
    for m in methods:
        name, sub = m
        e = errs[m]
        by_case = [np.max(e[case_of == c, ALPHA]) for c in range(len(CASES))]
        evals = TABLEAUX[name].stages * sub
        t = timing[m]
        rows.append((m, evals, by_case, t))
        label = name + (" (reference check)" if m == REFERENCE_CHECK else "")
        print(
            f"| {label} | {sub} | {evals} | "
            + " | ".join(fmt(x) for x in by_case)
            + f" | {t * 1e6:.2f} | {t / base:.2f} |"
        )
    if base_key == "production":
        print(f"| rk4_step (today's code) | 4 | 16 | | | | | {base * 1e6:.2f} | 1.00 |")
    return rows


def _print_state_tables(methods, errs, case_of, speed_of) -> None:
    """The other states' errors, the roll error by speed, and the FSAL tableaux."""
    print("\nMax |error| over all four cases, other states:\n")
    print("| method | substeps | " + " | ".join(f"{n} ({u})" for n, _, u in STATE_COLS) + " |")
    print("|---|---:|" + "---:|" * len(STATE_COLS))
    for m in methods:
        e = errs[m]
        print(
            f"| {m[0]} | {m[1]} | "
            + " | ".join(fmt(np.max(e[:, i])) for _, i, _ in STATE_COLS)
            + " |"
        )

    print("\nMax roll error by speed (random torques, moderate / violent):\n")
    print("| method | substeps | " + " | ".join(f"chi_dot {s:g}" for s in SPEEDS) + " |")
    print("|---|---:|" + "---:|" * len(SPEEDS))
    for m in methods:
        e = errs[m]
        cells = []
        for s in SPEEDS:
            mo = np.max(e[(speed_of == s) & (case_of == 1), ALPHA])
            vi = np.max(e[(speed_of == s) & (case_of == 3), ALPHA])
            cells.append(f"{fmt(mo)} / {fmt(vi)}")
        print(f"| {m[0]} | {m[1]} | " + " | ".join(cells) + " |")

    reuse = [
        f"{m[0]}"
        for m in methods
        if np.array_equal(TABLEAUX[m[0]].A[-1, :-1], TABLEAUX[m[0]].b[:-1])
        and TABLEAUX[m[0]].b[-1] == 0.0
    ]
    print(
        "\nTableaux whose last evaluated stage is f(y_new) (FSAL: reusable as the next k1, "
        f"but only if the torques did not change): {', '.join(sorted(set(reuse))) or 'none'}"
    )


def _print_recommendation(rows, base) -> int:
    """The cheapest method meeting the roll target, with a 10x margin if one does."""
    # Recommendation: fewest evaluations (then the smaller error: at equal evaluations the
    # measured costs differ by less than the timing noise) meeting the target in all four
    # cases with a 10x margin; else the cheapest meeting it at all.
    cand = [
        (ev, t, m, max(bc))
        for m, ev, bc, t in rows
        if m != REFERENCE_CHECK and ev < 16 and max(bc) <= TARGET
    ]
    print()
    if not cand:
        print(f"No method under 16 evaluations meets {TARGET:g} rad.")
        return 0
    safe = [c for c in cand if c[3] <= TARGET / 10] or cand
    ev, t, m, worst = min(safe, key=lambda c: (c[0], c[3]))
    print(
        f"Meeting {TARGET:g} rad (roll, every case) under 16 evaluations: "
        + ", ".join(
            f"{c[2][0]} x{c[2][1]} ({c[0]} evals, worst {c[3]:.1e}, "
            f"{TARGET / c[3]:.0f}x margin, cost {c[1] / base:.2f})"
            for c in sorted(cand)
        )
    )
    print(
        f"Recommendation: {m[0]} x{m[1]}: {ev} evaluations per control step, worst roll "
        f"error {worst:.1e} rad ({TARGET / worst:.0f}x below {TARGET:g}), cost "
        f"{t / base:.2f} x today's rk4 x4."
    )
    return 0


def main(argv=None):
    """Run the comparison and print its tables and recommendation; returns the exit status."""
    args = _parser().parse_args(argv)
    runs_per = args.runs or (2 if args.quick else 8)
    rounds = args.rounds or (3 if args.quick else 7)
    max_roll = math.radians(args.max_roll_deg)

    bike = CPABicycle()
    rng = np.random.default_rng(args.seed)
    runs = draw_runs(rng, runs_per, bike)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        refs = [reference(bike, run, max_roll, args.min_margin) for run in runs]
    t_ref = time.perf_counter() - t0
    compared = np.array([ref.shape[0] - 1 for ref in refs])

    methods = METHODS + [REFERENCE_CHECK]
    errs = {m: method_errors(bike, runs, refs, *m) for m in methods}
    case_of = np.array([CASES.index((r["start"], r["torque"])) for r in runs])
    speed_of = np.array([r["chi_dot"] for r in runs])
    check = generic_vs_production(bike, runs, refs)
    timing = time_methods(bike, runs, methods, rounds, max_roll, args.min_margin)
    base_key = "production" if "production" in timing else BASELINE
    base = timing[base_key]

    _print_setup(args, runs_per, rounds, t_ref, compared, case_of, check, timing, base_key, base)
    rows = _print_roll_table(methods, errs, case_of, timing, base, base_key)
    _print_state_tables(methods, errs, case_of, speed_of)
    return _print_recommendation(rows, base)


if __name__ == "__main__":
    sys.exit(main())
