"""Lane kernels (cpa_gym/model/_kernel_lanes.py) against the scalar kernel, per evaluation
and lane, measured side by side in this process; floating-point operations per evaluation,
achieved GFLOP/s and an estimate of the core's peak; whether the lane loops vectorised.

    python benchmarks/bench_kernel_lanes.py [--rounds 15]

Candidates, all over the same lanes (random states, the thesis bicycle's parameters, or for
the per-lane functions one random valid bicycle per lane):
  scalar path      state_derivative_into per lane in a compiled loop (what one env did per
                   evaluation: sin/cos of roll and steer, domain checks, mass_forcing, the
                   solve, dependent)
  scalar kernels   _kernel.mass_forcing + the cofactor solve + _kernel.dependent per lane,
                   from the same inputs X as the lane kernels (the same arithmetic)
  derivative_lanes_shared, accel_lanes_shared + dependent_lanes_shared (one parameter
                   vector), accel_lanes + dependent_lanes (P, one parameter vector per lane)
Each timing is the best of --rounds rounds; the candidates alternate within each round, so
the ratios compare like with like on a shared machine.

Floating-point operations are counted two ways: in the generated source (the loop body's
+, -, *, / with x**k counted as numba evaluates it, by repeated squaring; operations on
numeric literals only are folded by the compiler and not counted; negation is a sign flip,
not counted), and in the compiled machine code (packed add/sub/mul/div instructions of the
vectorised loop: each does one lane's operation for each of the lanes in its register, so
their number is the operations per lane). For shared parameters the source count excludes
operations on parameters only, which LLVM hoists out of the loop.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import math
import os
import re
import time

import numpy as np
from numba import njit

from cpa_gym import BicycleParameters
from cpa_gym.model import _kernel
from cpa_gym.model import _kernel_lanes as KL
from cpa_gym.model.bicycle import (
    ALPHA,
    ALPHA_DOT,
    CHI_DOT,
    PSI,
    PSI_DOT,
    SINGULAR_EPS,
    accelerations,
    state_derivative_into,
)

LANE_COUNTS = (16, 64, 256, 1024)


# --------------------------------------------------------------------------- scalar loops
@njit(cache=True)
def _scalar_path(S, T, p, out):
    d = np.empty(10)
    for i in range(S.shape[0]):
        state_derivative_into(S[i], T[0, i], T[1, i], p, d, SINGULAR_EPS)
        out[0, i], out[1, i], out[2, i] = d[7], d[8], d[9]
        out[3, i], out[4, i] = d[2], d[3]


@njit(cache=True)
def _scalar_lane(X, i, p, out):
    sa, ca, sp, cp = X[0, i], X[1, i], X[2, i], X[3, i]
    ad, pd, cd, Ts, Tr = X[4, i], X[5, i], X[6, i], X[7, i], X[8, i]
    out[0, i], out[1, i], out[2, i] = accelerations(sa, ca, sp, cp, ad, pd, cd, Ts, Tr, p)
    out[3, i], out[4, i], out[5, i], out[6, i] = _kernel.dependent(sa, ca, sp, cp, ad, pd, cd, p)


@njit(cache=True)
def _scalar_kernels(X, p, out):
    for i in range(X.shape[1]):
        _scalar_lane(X, i, p, out)


@njit(cache=True)
def _scalar_kernels_per_lane(X, Prows, out):
    for i in range(X.shape[1]):
        _scalar_lane(X, i, Prows[i], out)


@njit(cache=True)
def _scalar_energy(X, p, out):
    for i in range(X.shape[1]):
        out[i] = _kernel.energy(X[0, i], X[1, i], X[2, i], X[3, i], X[4, i], X[5, i], X[6, i], p)[0]


@njit(cache=True)
def _inputs(S, T, X):
    for i in range(S.shape[0]):
        X[0, i] = math.sin(S[i, ALPHA])
        X[1, i] = math.cos(S[i, ALPHA])
        X[2, i] = math.sin(S[i, PSI])
        X[3, i] = math.cos(S[i, PSI])
        X[4, i], X[5, i], X[6, i] = S[i, ALPHA_DOT], S[i, PSI_DOT], S[i, CHI_DOT]
        X[7, i], X[8, i] = T[0, i], T[1, i]


def _random_bicycles(rng, k):
    base = BicycleParameters.thesis()
    out = []
    while len(out) < k:
        ch = {}
        for f in dataclasses.fields(base):
            v = getattr(base, f.name)
            if isinstance(v, tuple):
                ch[f.name] = tuple(x * rng.uniform(0.8, 1.2) for x in v)
            elif isinstance(v, float):
                ch[f.name] = v * rng.uniform(0.8, 1.2)
        try:
            out.append(BicycleParameters(**ch).numeric_vector())
        except ValueError:
            pass
    return np.array(out)


# --------------------------------------------------------------------------- flop counts
def _pow_muls(k):
    """Multiplications numba spends on x**k (k > 0 an integer literal): repeated squaring."""
    return (k.bit_length() - 1) + (bin(k).count("1") - 1)


class _Counter(ast.NodeVisitor):
    """Counts the arithmetic of expressions; ``invariant`` names are loop-invariant (with
    shared parameters), and operations whose operands are all invariant are not counted."""

    def __init__(self, invariant):
        self.invariant = set(invariant)
        self.n = {"add": 0, "sub": 0, "mul": 0, "div": 0, "call": 0}

    def inv(self, node):
        """Whether ``node`` is loop-invariant (or a literal); counts its operations if not."""
        if isinstance(node, ast.Constant):
            return True
        if isinstance(node, ast.Name):
            return node.id in self.invariant
        if isinstance(node, ast.UnaryOp):
            return self.inv(node.operand)
        if isinstance(node, ast.Call):
            args = [self.inv(a) for a in node.args]
            if not all(args):
                self.n["call"] += 1
            return all(args)
        if isinstance(node, ast.BinOp):
            a, b = self.inv(node.left), self.inv(node.right)
            if a and b:
                return True
            if isinstance(node.op, ast.Pow):
                self.n["mul"] += _pow_muls(int(node.right.value))
            else:
                key = {ast.Add: "add", ast.Sub: "sub", ast.Mult: "mul", ast.Div: "div"}
                self.n[key[type(node.op)]] += 1
            return False
        raise TypeError(ast.dump(node))


def source_flops(fn, shared):
    """Arithmetic per lane in the loop body of a generated lane function."""
    tree = ast.parse(inspect.getsource(fn.py_func))
    body = tree.body[0].body
    invariant = set(KL.PARAMETERS) if shared else set()
    for st in body:  # before the loop: parameters, parameter-only terms
        if isinstance(st, ast.Assign):
            invariant.add(st.targets[0].id)
    loop = next(st for st in body if isinstance(st, ast.For))
    c = _Counter(invariant)
    for st in loop.body:
        if isinstance(st, ast.Assign) and isinstance(st.targets[0], ast.Name):
            if isinstance(st.value, ast.Subscript):  # a load from X or P
                continue
            if c.inv(st.value):
                c.invariant.add(st.targets[0].id)
    return c.n


_PACKED = re.compile(r"\bv?(add|sub|mul|div|sqrt)pd\s+[^\n]*%([xyz])mm")
_WIDTH = {"x": 2, "y": 4, "z": 8}


def machine_code(fn, args):
    """Compile ``fn`` afresh (numba shows no machine code for cached functions) and count its
    packed double arithmetic: {register: {op: count}}."""
    f = njit(error_model="numpy")(fn.py_func)
    f(*args)
    asm = f.inspect_asm(f.signatures[0])
    counts = {}
    for op, reg in _PACKED.findall(asm):
        counts.setdefault(reg, {}).setdefault(op, 0)
        counts[reg][op] += 1
    counts["scalar"] = len(re.findall(r"\bv?(add|sub|mul|div)sd\b", asm))
    return counts


@njit(cache=True)
def _add_chain(x, c, n):
    for _ in range(n):
        x = x + c  # each add waits for the previous one: no reordering without fastmath
    return x


def measured_clock(rounds=7, n=20_000_000):
    """Core clock (GHz) from a chain of dependent float adds, at 3 cycles each (the FADD
    latency of AMD Zen 1-4 and of recent Intel cores)."""
    _add_chain(1.0, 1e-9, 10)
    best = math.inf
    for _ in range(rounds):
        t0 = time.perf_counter()
        _add_chain(1.0, 1e-9, n)
        best = min(best, time.perf_counter() - t0)
    return 3 * n / best * 1e-9


def _synthetic(kind, chains=12, steps=16):
    """A lane loop of independent multiply and/or add chains in registers: the arithmetic
    throughput this core reaches in the lane kernels' form (same compiler, no FMA)."""
    L = ["def f(X, out):", "    for i in range(X.shape[1]):"]
    L += [f"        a{c} = X[{c % 4}, i] + {c}.0" for c in range(chains)]
    for _ in range(steps):
        for c in range(chains):
            op = "*" if kind == "mul" or (kind == "mix" and c % 2 == 0) else "+"
            L.append(f"        a{c} = a{c} {op} {'1.0000001' if op == '*' else '1e-9'}")
    L.append("        out[i] = " + " + ".join(f"a{c}" for c in range(chains)))
    ns = {}
    exec("\n".join(L), ns)
    return njit(error_model="numpy")(ns["f"]), chains * steps


def synthetic_gflops(kind, rounds=15, n=512):
    """GFLOP/s of the synthetic lane loop ``kind`` (mul, add or mix), best of ``rounds``."""
    f, ops = _synthetic(kind)
    X, out = np.random.default_rng(0).random((4, n)), np.empty(n)
    f(X, out)
    best = math.inf
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(200):
            f(X, out)
        best = min(best, (time.perf_counter() - t0) / 200)
    return ops * n / best * 1e-9


def _cpu():
    info = {}
    with open("/proc/cpuinfo") as fh:
        for line in fh:
            if ":" in line:
                k, v = (s.strip() for s in line.split(":", 1))
                info.setdefault(k, v)
    return info


# --------------------------------------------------------------------------- timing
def best_times(fns, n, rounds, target=0.02):
    """Best time per call and lane (s) of each function in ``fns`` over ``n`` lanes, repeated to
    last about ``target`` s a round."""
    for f in fns.values():
        f()
    reps = {}
    for k, f in fns.items():
        t0 = time.perf_counter()
        f()
        reps[k] = max(1, int(target / max(time.perf_counter() - t0, 1e-7)))
    best = dict.fromkeys(fns, math.inf)
    for _ in range(rounds):
        for k, f in fns.items():
            r = reps[k]
            t0 = time.perf_counter()
            for _ in range(r):
                f()
            best[k] = min(best[k], (time.perf_counter() - t0) / r / n)
    return best


def _lane_times(rng, p, bikes, rounds) -> list:
    """(n, best time per function, whether the lane and scalar kernels agree bit for bit)
    per lane count."""
    rows = []
    for n in LANE_COUNTS:
        S = np.zeros((n, 10))
        S[:, ALPHA : PSI + 1] = rng.uniform(-1, 1, (n, 2))
        S[:, ALPHA_DOT : PSI_DOT + 1] = rng.uniform(-5, 5, (n, 2))
        S[:, CHI_DOT] = rng.uniform(-150, 150, n)
        T = rng.uniform(-2, 2, (2, n))
        X = np.empty((9, n))
        _inputs(S, T, X)
        Prows = np.ascontiguousarray(bikes[rng.integers(0, len(bikes), n)])
        P = np.ascontiguousarray(Prows.T)
        o = {k: np.empty((7, n)) for k in ("path", "kern", "kpl", "d7", "sh", "pl")}
        e = {k: np.empty(n) for k in ("s", "sh", "pl")}
        fns = {
            "scalar path": lambda: _scalar_path(S, T, p, o["path"]),
            "scalar kernels": lambda: _scalar_kernels(X, p, o["kern"]),
            "scalar kernels, per-lane p": lambda: _scalar_kernels_per_lane(X, Prows, o["kpl"]),
            "derivative_lanes_shared": lambda: KL.derivative_lanes_shared(X, p, o["d7"]),
            "accel+dependent_lanes_shared": lambda: (
                KL.accel_lanes_shared(X, p, o["sh"][:3]),
                KL.dependent_lanes_shared(X, p, o["sh"][3:]),
            ),
            "accel+dependent_lanes (P)": lambda: (
                KL.accel_lanes(X, P, o["pl"][:3]),
                KL.dependent_lanes(X, P, o["pl"][3:]),
            ),
            "scalar energy": lambda: _scalar_energy(X, p, e["s"]),
            "energy_lanes_shared": lambda: KL.energy_lanes_shared(X, p, e["sh"]),
            "energy_lanes (P)": lambda: KL.energy_lanes(X, P, e["pl"]),
        }
        t = best_times(fns, n, rounds)
        same = (
            np.array_equal(o["kern"].view(np.uint64), o["d7"].view(np.uint64))
            and np.array_equal(o["kern"].view(np.uint64), o["sh"].view(np.uint64))
            and np.array_equal(o["kpl"].view(np.uint64), o["pl"].view(np.uint64))
            and np.array_equal(e["s"].view(np.uint64), e["sh"].view(np.uint64))
        )
        rows.append((n, t, same))
    return rows


def _print_times(rows, rounds) -> None:
    print("\nTime per evaluation per lane (ns), best of", rounds, "rounds")
    names = list(rows[0][1])
    print(f"{'':30s}" + "".join(f"{'n=' + str(n):>10s}" for n, _, _ in rows))
    for k in names:
        print(f"{k:30s}" + "".join(f"{t[k] * 1e9:10.1f}" for _, t, _ in rows))
    print("\nRatios (larger = the second is faster)")
    ratios = [
        ("scalar path / derivative_lanes_shared", "scalar path", "derivative_lanes_shared"),
        ("scalar kernels / derivative_lanes_shared", "scalar kernels", "derivative_lanes_shared"),
        (
            "scalar kernels / accel+dependent_lanes_shared",
            "scalar kernels",
            "accel+dependent_lanes_shared",
        ),
        (
            "scalar kernels per-lane p / accel+dependent_lanes (P)",
            "scalar kernels, per-lane p",
            "accel+dependent_lanes (P)",
        ),
        (
            "per-lane (P) / shared (accel+dependent)",
            "accel+dependent_lanes (P)",
            "accel+dependent_lanes_shared",
        ),
        (
            "accel+dependent_shared / derivative_lanes_shared",
            "accel+dependent_lanes_shared",
            "derivative_lanes_shared",
        ),
        ("scalar energy / energy_lanes_shared", "scalar energy", "energy_lanes_shared"),
        ("energy_lanes (P) / energy_lanes_shared", "energy_lanes (P)", "energy_lanes_shared"),
    ]
    for label, a, b in ratios:
        print(f"{label:55s}" + "".join(f"{t[a] / t[b]:8.2f}" for _, t, _ in rows))
    print("bit-identical lane vs scalar kernels at every n:", all(s for _, _, s in rows))


def _flop_counts() -> dict:
    """Per lane function: (flops counted in the source, in the vector loop's machine code,
    doubles per instruction), printed as a table."""
    n = 16
    X = np.full((9, n), 0.5)
    P = np.full((KL.N_PARAMS, n), 0.5)
    pv = np.full(KL.N_PARAMS, 0.5)
    funcs = {
        "derivative_lanes_shared": (KL.derivative_lanes_shared, (X, pv, np.empty((7, n)))),
        "accel_lanes_shared": (KL.accel_lanes_shared, (X, pv, np.empty((3, n)))),
        "dependent_lanes_shared": (KL.dependent_lanes_shared, (X, pv, np.empty((4, n)))),
        "accel_lanes": (KL.accel_lanes, (X, P, np.empty((3, n)))),
        "dependent_lanes": (KL.dependent_lanes, (X, P, np.empty((4, n)))),
        "energy_lanes_shared": (KL.energy_lanes_shared, (X, pv, np.empty(n))),
        "energy_lanes": (KL.energy_lanes, (X, P, np.empty(n))),
    }
    print("\nFloating-point operations per lane and evaluation")
    print(
        f"{'':26s}{'source: +':>10s}{'-':>6s}{'*':>6s}{'/':>5s}{'calls':>6s}{'total':>7s}"
        f"   machine code (vector loop): per lane by op, width"
    )
    flops = {}
    for name, (fn, a) in funcs.items():
        c = source_flops(fn, name.endswith("_shared"))
        tot = c["add"] + c["sub"] + c["mul"] + c["div"]
        mc = machine_code(fn, a)
        vec = {r: d for r, d in mc.items() if r in _WIDTH}
        reg = max(vec, key=lambda r: sum(vec[r].values())) if vec else None
        mtot = sum(vec[reg].values()) if reg else 0
        flops[name] = (tot, mtot, _WIDTH[reg] if reg else 1)
        desc = (
            (
                ", ".join(f"{k} {v}" for k, v in sorted(vec[reg].items()))
                + f" = {mtot} on {reg}mm ({_WIDTH[reg]} doubles)"
            )
            if reg
            else "NOT VECTORISED"
        )
        print(
            f"{name:26s}{c['add']:10d}{c['sub']:6d}{c['mul']:6d}{c['div']:5d}{c['call']:6d}"
            f"{tot:7d}   {desc}"
        )
    return flops


def _print_peak(flops, rows) -> None:
    """The CPU, its nominal and synthetic peak, and what the lane kernels achieve."""
    cpu = _cpu()
    mhz = float(cpu.get("cpu MHz", "nan"))
    ghz = measured_clock()
    fam, model = int(cpu.get("cpu family", 0)), int(cpu.get("model", 0))
    flags = cpu.get("flags", "").split()
    width = flops["derivative_lanes_shared"][2]
    print(
        f"\nCPU: {cpu.get('model name')}, family {fam} model {model}, "
        f"avx512f={'avx512f' in flags}, avx2={'avx2' in flags}, fma={'fma' in flags}; "
        f"the lane loops run {width} doubles per instruction. Clock: {mhz / 1e3:.2f} GHz "
        f"in /proc/cpuinfo, {ghz:.2f} GHz measured (dependent adds, 3 cycles each)"
    )
    # Peak without FMA: the code has no fused multiply-adds (contraction changes the last bit),
    # so a multiply and an add are separate instructions. AMD Zen (family 23 = Zen 1/2,
    # family 25 = Zen 3/4): two FP pipes multiply and two others add, each 128 bits wide on
    # Zen 1 and 256 bits on Zen 2-4 (Zen 4 runs a 512-bit instruction as two 256-bit
    # halves). Nominal peak = (2 multiply + 2 add pipes) x doubles per pipe, per cycle.
    # The clock is measured (it boosts above /proc/cpuinfo's figure, and varies with load),
    # and so is what the core reaches on synthetic lane loops of independent chains.
    per_pipe = 2 if fam == 23 and model < 0x30 else 4
    peak_cycle = 4 * per_pipe
    peak = peak_cycle * ghz
    syn = {k: synthetic_gflops(k) for k in ("mul", "add", "mix")}
    ghz2 = measured_clock()
    print(
        f"nominal peak: (2 multiply + 2 add pipes) x {per_pipe} doubles = {peak_cycle} "
        f"FLOP/cycle/core without FMA, x {ghz:.2f} GHz = {peak:.1f} GFLOP/s per core "
        f"(clock measured again after: {ghz2:.2f} GHz)"
    )
    print(
        "measured on synthetic lane loops (12 independent chains): "
        + ", ".join(f"{k} {v:.1f} GFLOP/s" for k, v in syn.items())
        + f"; i.e. {syn['mul'] / ghz:.1f} multiplies, {syn['add'] / ghz:.1f} adds, "
        f"{syn['mix'] / ghz:.1f} mixed per cycle"
    )
    speak = syn["mix"]
    t = rows[-1][1]
    print(
        f"\nAchieved at n = {rows[-1][0]}, one core (operations counted in the source / in "
        f"the machine code), as a fraction of the nominal peak / of the synthetic mixed "
        f"loop's {speak:.1f} GFLOP/s:"
    )
    both = lambda a, b: (flops[a][0] + flops[b][0], flops[a][1] + flops[b][1])  # noqa: E731
    for name, fl in (
        ("derivative_lanes_shared", flops["derivative_lanes_shared"][:2]),
        ("accel+dependent_lanes_shared", both("accel_lanes_shared", "dependent_lanes_shared")),
        ("accel+dependent_lanes (P)", both("accel_lanes", "dependent_lanes")),
        ("energy_lanes_shared", flops["energy_lanes_shared"][:2]),
    ):
        g_src, g_mc = fl[0] / t[name] * 1e-9, fl[1] / t[name] * 1e-9
        print(
            f"  {name:30s} {g_src:5.1f} / {g_mc:5.1f} GFLOP/s = {g_mc / peak:4.0%} nominal, "
            f"{g_mc / speak:4.0%} synthetic (machine-code count); "
            f"{t[name] * ghz * 1e9:4.0f} cycles per lane"
        )


def main(argv=None):
    """Run the benchmark and print its tables."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=15)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    p = BicycleParameters.thesis().numeric_vector()
    bikes = _random_bicycles(rng, 64)
    print(f"load average at start: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    rows = _lane_times(rng, p, bikes, args.rounds)
    _print_times(rows, args.rounds)
    _print_peak(_flop_counts(), rows)
    print(f"load average at end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
