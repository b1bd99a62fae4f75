"""``python -m cpa_gym_agents distill``: behaviour cloning and DAgger from a teacher (default
``mpc-rt``) into the network of a trained policy, written in the safe format.

Round 0 rides the teacher itself (behaviour cloning); every later round rides the student,
the teacher acting instead with probability ``--beta`` ** round per episode (DAgger, Ross et
al. 2011), and the teacher labels every observation the student visits. The teacher
shadows each episode: it sees the episode's observations in order, so its warm-started plan
follows the ridden trajectory (``mpc-rt``'s labels then cost one SQP step each). After each
round the student's action mean (the network's deterministic action before clipping) is
fitted to all labels so far by mean squared error (Adam, ``--epochs`` passes, batches of
``--batch``); the observations go through the student's own VecNormalize statistics,
unchanged, clipped at ``--clip-obs`` standard deviations if given (the shipped policies
clip at 10, 27.5 deg of roll: larger leans all look alike to them). Episode i of round r
starts from seed ``--seed`` + 1000 r + i (of ``--env`` with ``--env-kwargs``), at a target speed
drawn from ``--speeds`` (default: the task's own draw) and an initial roll uniform in
+-``--max-roll`` degrees. With ``--leans REPORT`` (a ``python -m cpa_gym.analysis
recoverable`` JSON) a share ``--lean-share`` of the episodes instead starts from a lean alone
(steer and rates zero, at the target speed: the starts of ``python -m cpa_gym_agents
ceiling``), uniform in magnitude up to the report's alpha*(v) at that speed, either sign, and
lasts ``--lean-seconds``: the leans beyond +-``--max-roll`` that the fast end can recover.
With ``--turn-share S`` a share S of the other episodes are the README's turns: from
+-``TURN_ROLL_DEG`` of roll with the heading commanded ``TURN_DEG`` either way at reset
(the manoeuvre a balance policy is judged on that a +-20 deg start never asks for).

    python -m cpa_gym_agents distill --init agents/pretrained/full-range --out DIR
        [--teacher mpc-rt [--teacher-kwargs JSON]] [--rounds 6] [--episodes 10]
        [--speeds 0.56 0.8 ...]
        [--max-roll 20] [--beta 0.5] [--epochs 20] [--batch 256] [--lr 1e-4] [--seed S]
        [--leans REPORT.json [--lean-share 0.5] [--lean-seconds 4]] [--turn-share S]
        [--clip-obs C]
        [--env ID] [--env-kwargs JSON]

``DIR`` gets ``policy.json`` and ``normalize.npz`` of ``--init`` (the latter with the clip
of ``--clip-obs`` if given), the fitted weights
(``policy.npz``) and a ``meta.json`` with a ``distilled`` record (command, teacher,
rounds, labels, loss per round, seconds); ``load_policy(DIR)`` loads it. ``labels.npz``
beside them holds every labelled observation (``observations``, teacher ``actions``,
``round``).
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import rundir
from ..cli import json_object, one_line, prog
from ..policies.export import write_json, write_npz
from ..policies.loading import load_policy
from ..policies.registry import BASELINES, make_baseline, make_policy
from ..policies.safe_format import normalize_arrays
from ..tasks import make_env, task_info

__all__ = ["LeanStarts", "turn_options", "ride_and_label", "fit", "distill", "main", "LABELS"]

#: The labelled observations of a run, beside its policy files (not part of the policy).
LABELS = "labels.npz"
#: The turns of ``--turn-share``: the initial roll range and the heading commanded at reset.
TURN_ROLL_DEG, TURN_DEG = 3.0, 45.0


def turn_options(opts: dict, rng) -> dict:
    """``opts`` with one turn's start: roll uniform in +-``TURN_ROLL_DEG`` (the other
    perturbations the task's own), the heading commanded ``TURN_DEG`` to either side."""
    sign = float(rng.choice([-1.0, 1.0]))
    alpha = float(rng.uniform(-1.0, 1.0)) * math.radians(TURN_ROLL_DEG)
    return {**opts, "alpha": alpha, "target_heading": sign * math.radians(TURN_DEG)}


@dataclass(frozen=True)
class LeanStarts:
    """Episodes from a lean alone: with probability ``share``, a lean uniform in magnitude
    up to alpha*(v) (``alpha_star_deg`` at ``speeds``, interpolated, clipped at the ends),
    steer and rates zero, for ``steps`` control steps."""

    speeds: tuple
    alpha_star_deg: tuple
    share: float
    steps: int

    @classmethod
    def from_report(cls, path, share: float, seconds: float, dt: float) -> LeanStarts:
        """From a ``recoverable`` report (its ``speeds`` and ``bracket_deg`` lower ends)."""
        rep = json.loads(Path(path).read_text())
        lows = tuple(float(lo) for lo, _ in rep["bracket_deg"])
        if not lows or len(lows) != len(rep["speeds"]) or not all(map(math.isfinite, lows)):
            raise ValueError(f"{path}: needs finite bracket_deg for each of its speeds")
        return cls(tuple(map(float, rep["speeds"])), lows, share, max(1, round(seconds / dt)))

    def options(self, speed: float, rim: float, rng) -> dict:
        """Reset options of one lean start at target ``speed``."""
        top = math.radians(float(np.interp(speed, self.speeds, self.alpha_star_deg)))
        alpha = float(rng.choice([-1.0, 1.0]) * rng.uniform(0.0, top))
        return {
            "alpha": alpha,
            "psi": 0.0,
            "alpha_dot": 0.0,
            "psi_dot": 0.0,
            "chi_dot": speed / rim,
            "target_speed": speed,
        }


def ride_and_label(
    env, student, teacher, episodes, seed, speeds, beta, rng, leans=None, turn_share=0.0
):
    """(observations (n, obs), teacher actions (n, 2), episodes the student rode to their
    end without falling):
    ``episodes`` episodes, each ridden by the teacher with probability ``beta``, else by
    ``student`` (None: always the teacher), every observation labelled by the teacher; with
    ``leans`` (``LeanStarts``, needs ``speeds``) some start from a lean alone, and a share
    ``turn_share`` of the others are turns (``turn_options``)."""
    obs_all, act_all, survived = [], [], 0
    for i in range(episodes):
        opts = {} if not speeds else {"target_speed": float(rng.choice(speeds))}
        steps = None
        if leans is not None and rng.random() < leans.share:
            opts = leans.options(opts["target_speed"], task_info(env).rim, rng)
            steps = leans.steps
        elif turn_share > 0.0 and rng.random() < turn_share:  # no draw without turns
            opts = turn_options(opts, rng)
        obs, _ = env.reset(seed=seed + i, options=opts)
        by_teacher = student is None or rng.random() < beta
        term = trunc = False
        t = 0
        while not (term or trunc or t == steps):
            start = np.array([t == 0])
            label = teacher.act(obs[None], episode_start=start)[0]
            a = label if by_teacher else student.act(obs[None], episode_start=start)[0]
            obs_all.append(obs)
            act_all.append(label)
            obs, _, term, trunc, _ = env.step(a)
            t += 1
        survived += not by_teacher and not term
    return np.array(obs_all, np.float32), np.array(act_all, np.float32), survived


def fit(student, obs, labels, epochs, batch, lr, seed) -> float:
    """Fit the network's action mean at the normalised ``obs`` to ``labels`` (MSE); the
    last epoch's mean loss."""
    import torch as th

    th.manual_seed(seed)
    net = student.model
    x = th.as_tensor(np.asarray(student.normalize(obs), np.float32))
    y = th.as_tensor(labels)
    opt = th.optim.Adam(net.parameters(), lr=lr)
    net.set_training_mode(True)
    loss_sum = 0.0
    for _ in range(epochs):
        perm, loss_sum = th.randperm(len(x)), 0.0
        for j in range(0, len(x), batch):
            idx = perm[j : j + batch]
            mean = net.get_distribution(x[idx]).distribution.mean
            loss = th.mean((mean - y[idx]) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
            loss_sum += loss.item() * len(idx)
    net.set_training_mode(False)
    return loss_sum / len(x)


def _write(init: Path, out: Path, student, record: dict, X: list, Y: list) -> None:
    """The safe format of the fitted student in ``out`` (the spec and statistics of
    ``init``; its meta with the ``distilled`` record), and ``LABELS``: every round's
    observations and teacher actions, to fit again without riding the teacher again."""
    out.mkdir(parents=True, exist_ok=True)
    rounds = np.concatenate([np.full(len(x), r, np.int32) for r, x in enumerate(X)])
    labels = {"observations": np.concatenate(X), "actions": np.concatenate(Y), "round": rounds}
    write_npz(out / LABELS, labels)
    spec = json.loads((init / rundir.POLICY_JSON).read_text())
    spec.pop("source", None)  # not exported from a model.zip
    spec.pop("check", None)
    weights = {k: v.detach().cpu().numpy() for k, v in student.model.state_dict().items()}
    write_npz(out / rundir.POLICY_WEIGHTS, weights)
    if record.get("clip_obs") is None:
        shutil.copyfile(init / rundir.NORMALIZE, out / rundir.NORMALIZE)
    else:  # the init's statistics with the wider clip the student was fitted with
        write_npz(out / rundir.NORMALIZE, normalize_arrays(student.vec_normalize))
    meta = json.loads((init / rundir.META).read_text())
    meta["name"] = "distilled"
    meta["distilled"] = record
    write_json(out / rundir.META, meta)
    write_json(out / rundir.POLICY_JSON, spec)


def distill(a, log=print) -> dict:
    """The rounds of the module docstring for parsed arguments ``a``; returns the record."""
    init = Path(a.init)
    env = make_env(a.env, {**a.env_kwargs, "init_roll": math.radians(a.max_roll)})
    student = load_policy(init)
    if a.clip_obs is not None:
        # the init's VecNormalize clips at its own clip_obs standard deviations (10 for the
        # shipped policies: 27.5 deg of roll), where the leans the fast end recovers reach 45
        if student.vec_normalize is None:
            raise SystemExit(f"distill: --clip-obs: {init} has no observation statistics")
        student.vec_normalize.clip_obs = float(a.clip_obs)
    if a.teacher_kwargs:
        teacher = make_baseline(a.teacher, env, **a.teacher_kwargs)
    else:
        teacher = make_policy(a.teacher, env)
    rng = np.random.default_rng(a.seed)
    leans = None
    if a.leans:
        leans = LeanStarts.from_report(a.leans, a.lean_share, a.lean_seconds, task_info(env).dt)
    X, Y, rounds, t0 = [], [], [], time.perf_counter()
    for r in range(a.rounds + 1):
        x, y, kept = ride_and_label(
            env,
            None if r == 0 else student,
            teacher,
            a.episodes,
            a.seed + 1000 * r,
            a.speeds,
            a.beta**r,
            rng,
            leans,
            a.turn_share,
        )
        X.append(x)
        Y.append(y)
        loss = fit(student, np.concatenate(X), np.concatenate(Y), a.epochs, a.batch, a.lr, a.seed)
        rounds.append({"round": r, "labels": len(x), "student_survived": int(kept), "loss": loss})
        log(
            f"round {r}: {len(x)} labels ({sum(len(v) for v in X)} in all), student survived "
            f"{kept} of its episodes, loss {loss:.4g}, {time.perf_counter() - t0:.0f} s"
        )
    record = {
        "command": " ".join(
            ["python -m cpa_gym_agents distill"] + [shlex.quote(v) for v in a.argv]
        ),
        "teacher": a.teacher,
        "teacher_kwargs": a.teacher_kwargs,
        "init": str(init),
        "clip_obs": a.clip_obs,
        "turn_share": a.turn_share,
        "rounds": rounds,
        "seconds": round(time.perf_counter() - t0, 1),
    }
    _write(init, Path(a.out), student, record, X, Y)
    return record


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=prog("distill"), description=__doc__.split("\n")[0])
    ap.add_argument("--init", required=True, help="the student: a policy in the safe format")
    ap.add_argument("--out", required=True)
    ap.add_argument("--teacher", default="mpc-rt", help="baseline name or policy path")
    ap.add_argument(
        "--teacher-kwargs",
        type=json_object,
        default={},
        help="a baseline teacher's keywords (JSON), e.g. '{\"margin_backoff\": 0.03}'",
    )
    ap.add_argument("--env", default="CPABicycleFullRange-v1")
    ap.add_argument(
        "--env-kwargs",
        type=json_object,
        default={},
        help="task keywords of the episodes (JSON), e.g. heading commands",
    )
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--episodes", type=int, default=10, help="episodes per round")
    ap.add_argument("--speeds", type=float, nargs="*", default=None)
    ap.add_argument("--max-roll", type=float, default=20.0, metavar="DEG")
    ap.add_argument("--beta", type=float, default=0.5)
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--seed", type=int, default=9200000)
    ap.add_argument("--leans", help="a recoverable report: some episodes from a lean alone")
    ap.add_argument("--lean-share", type=float, default=0.5)
    ap.add_argument("--lean-seconds", type=float, default=4.0)
    ap.add_argument(
        "--turn-share", type=float, default=0.0, help="of the other episodes: 45 deg turns"
    )
    ap.add_argument(
        "--clip-obs", type=float, help="the student's VecNormalize clip (default: --init's)"
    )
    return ap


def _check_probe(ap, a, probe) -> None:
    """``ap.error`` where the task ``probe`` takes no turn or the teacher not its keywords."""
    if a.turn_share > 0.0:
        try:
            probe.reset(seed=0, options=turn_options({}, np.random.default_rng(0)))
        except (TypeError, ValueError) as e:
            ap.error(f"--turn-share: the task takes no turn ({one_line(e)})")
    if a.teacher_kwargs:
        if a.teacher not in BASELINES:
            ap.error(f"--teacher-kwargs: only a baseline teacher takes keywords, not {a.teacher}")
        try:
            make_baseline(a.teacher, probe, **a.teacher_kwargs)
        except (TypeError, ValueError) as e:
            ap.error(f"--teacher-kwargs: {one_line(e)}")


def _check(ap, a) -> None:
    """``ap.error`` on the first argument out of range, unreadable or not matching."""
    for name, ok in (
        ("--rounds", a.rounds >= 0),
        ("--episodes", a.episodes >= 1),
        ("--epochs", a.epochs >= 1),
        ("--batch", a.batch >= 1),
        ("--beta", 0.0 <= a.beta <= 1.0),
        ("--lr", a.lr > 0.0),
        ("--max-roll", math.isfinite(a.max_roll) and 0.0 <= a.max_roll < 90.0),
        ("--lean-share", 0.0 <= a.lean_share <= 1.0),
        ("--lean-seconds", math.isfinite(a.lean_seconds) and a.lean_seconds > 0.0),
        ("--turn-share", 0.0 <= a.turn_share <= 1.0),
        ("--clip-obs", a.clip_obs is None or (math.isfinite(a.clip_obs) and a.clip_obs > 0.0)),
    ):
        if not ok:
            ap.error(f"{name} is out of range: {getattr(a, name[2:].replace('-', '_'))}")
    if "init_roll" in a.env_kwargs:
        ap.error("--env-kwargs: give the initial roll as --max-roll")
    try:
        probe = make_env(a.env, {**a.env_kwargs, "init_roll": math.radians(a.max_roll)})
    except (TypeError, ValueError) as e:
        ap.error(f"--env / --env-kwargs: {one_line(e)}")
    try:
        _check_probe(ap, a, probe)
    finally:
        probe.close()
    if not (Path(a.init) / rundir.POLICY_JSON).is_file():
        ap.error(f"--init {a.init} has no {rundir.POLICY_JSON}: give a safe-format policy")
    if a.leans:
        if not a.speeds:
            ap.error("--leans needs --speeds (a lean's size depends on its speed)")
        try:
            LeanStarts.from_report(a.leans, a.lean_share, a.lean_seconds, 1.0)  # the file
        except (OSError, ValueError, KeyError, TypeError) as e:
            ap.error(f"--leans {a.leans}: {e}")


def main(argv=None) -> int:
    """The command line (module docstring)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    ap = _parser()
    a = ap.parse_args(argv)
    a.argv = argv
    _check(ap, a)
    record = distill(a)
    print(
        f"wrote {a.out} ({sum(r['labels'] for r in record['rounds'])} labels, "
        f"{record['seconds']:.0f} s)"
    )
    return 0
