"""When is a task solved? The full-range targets as one check, and a training callback that
applies it periodically, so that a recipe is judged by its *time to solve* (env steps and
wall-clock until the policy meets the targets), not by its return.

The full-range targets (README, "Targets"), on the batched vector env of the task, with the heading
criterion of ``cpa_gym_agents.evaluation.evaluate`` (balanced = survived, upright, at speed, on the
commanded heading):

* from +-3 deg of initial roll: balanced in at least ``min_rate`` (default 99 %) of the
  episodes at every speed of ``FULL_RANGE_GRID``;
* from +-20 deg: at every grid speed at least the heading-holding LQR's rate on the same
  episodes, and strictly above it wherever the LQR's is below 90 %;
* with ``turn_deg`` set (the heading task's turning target, off by default): from +-3 deg
  with the command ``turn_deg`` left and right of the heading at reset, balanced in at least
  95 % of the episodes at every grid speed from 0.8 m/s.

A periodic check uses few episodes per speed (``episodes``, default 20) on seeds that
training never uses; a policy that passes it is confirmed on more episodes and other seeds
before any claim (``cpa_gym_agents.selection.seeds`` does both).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np

from ..policies.loading import SB3Policy
from ..policies.registry import make_baseline
from ..rollouts.episodes import evaluate
from ..rollouts.metrics import summarize
from ..rundir import atomic_write
from ..task_ids import SOLVE_ENV_IDS
from ..tasks import make_env

__all__ = [
    "FULL_RANGE_GRID",
    "SMALL_ROLL_DEG",
    "LARGE_ROLL_DEG",
    "SolveCheck",
    "live_policy",
    "SolveCallback",
    "meets_targets",
    "judged_turns",
    "CHECK_SEED",
    "state_kwargs",
]

FULL_RANGE_GRID = (0.56, 0.8, 1.2, 1.8, 2.45, 3.0, 3.5, 3.88)  # m/s
SMALL_ROLL_DEG = 3.0
LARGE_ROLL_DEG = 20.0
LQR_HIGH = 0.9  # where the LQR balances less often than this, the policy must beat it
TURN_RATE = 0.95  # the turning target: balanced after a turn of turn_deg ...
TURN_MIN_SPEED = 0.8  # ... at every grid speed from this one (m/s)
SOLVE_JSON = "solve.json"
# : First seed of the periodic checks (``train.py`` and ``cpa_gym_agents.selection.seeds`` alike, so
# that a : ``python train.py --seed S`` run stops where seed S of a recipe report did).
CHECK_SEED = 5_000_000
BEST_DIR = "solve_best"  # RUN/solve_best/model.zip: the best check's model


def _rates(results, speeds, key="success") -> list[float]:
    by = summarize(results)["by_speed"]
    return [by[str(round(float(v), 6))][key] for v in speeds]


def judged_turns(turns: dict, speeds=FULL_RANGE_GRID) -> list[tuple]:
    """(degrees, speed index, rate) of every cell of ``turns`` ({degrees: per-speed rates})
    that the turning target judges: the speeds from ``TURN_MIN_SPEED`` up."""
    return [
        (deg, i, r)
        for deg, rates in turns.items()
        for i, (v, r) in enumerate(zip(speeds, rates, strict=False))
        if v >= TURN_MIN_SPEED - 1e-9
    ]


def meets_targets(
    small, large, lqr_large, min_rate: float = 0.99, turns=None, speeds=FULL_RANGE_GRID
) -> tuple[bool, list[str]]:
    """Whether per-speed balanced rates meet the targets, and the reasons they do not;
    ``turns``: {degrees: per-speed rates} of the turning target (``speeds`` says which
    speeds it covers)."""
    why = []
    for deg, i, r in judged_turns(turns or {}, speeds):
        if r < TURN_RATE:
            why.append(f"speed {i}: {r:.0%} < {TURN_RATE:.0%} turning {deg:+g} deg")
    for i, r in enumerate(small):
        if r < min_rate:
            why.append(f"speed {i}: {r:.0%} < {min_rate:.0%} from +-{SMALL_ROLL_DEG:g} deg")
    for i, (r, q) in enumerate(zip(large, lqr_large, strict=False)):
        if r < q or (q < LQR_HIGH and r <= q):
            why.append(f"speed {i}: {r:.0%} vs LQR {q:.0%} from +-{LARGE_ROLL_DEG:g} deg")
    return not why, why


@dataclasses.dataclass
class SolveCheck:
    """The targets on ``episodes`` episodes per grid speed from seed ``seed`` (episode k of speed i:
    seed + k + i * episodes, as ``cpa_gym_agents.evaluation.evaluate``), on the task ``env_id`` with
    ``env_kwargs`` (the evaluation task: the registered one, not a training variant)."""

    env_id: str = SOLVE_ENV_IDS[0]
    env_kwargs: dict | None = None
    episodes: int = 20
    seed: int = 5_000_000
    speeds: tuple = FULL_RANGE_GRID
    min_rate: float = 0.99
    turn_deg: float | None = None

    def __post_init__(self):
        """Build the probe env and the LQR reference once."""
        self.kw = dict(self.env_kwargs or {})
        state = state_kwargs(self.kw)
        lqr = make_baseline("lqr", make_env(self.env_id, state))
        self.lqr_large = self.run(lqr, LARGE_ROLL_DEG, kw=state)

    def run(
        self,
        policy,
        roll_deg: float,
        key: str = "success",
        turn_deg: float | None = None,
        kw: dict | None = None,
    ) -> list[float]:
        """Per target speed, the rate ``key`` of ``policy`` from initial rolls of +-``roll_deg``
        degrees (with a command ``turn_deg`` left of the heading at reset, if given), on the
        task with ``kw`` (default: the check's)."""
        opts = None if turn_deg is None else {"target_heading": math.radians(turn_deg)}
        res = evaluate(
            policy,
            self.episodes,
            self.seed,
            {**(self.kw if kw is None else kw), "init_roll": math.radians(roll_deg)},
            list(self.speeds),
            env_id=self.env_id,
            options=opts,
        )
        self._last = res
        return _rates(res, self.speeds, key)

    def __call__(self, policy) -> dict:
        """The balanced and survived rates of ``policy`` on the small- and large-roll grids, and
        whether they meet the targets."""
        small = self.run(policy, SMALL_ROLL_DEG)
        small_survived = _rates(self._last, self.speeds, "survival")
        large = self.run(policy, LARGE_ROLL_DEG)
        large_survived = _rates(self._last, self.speeds, "survival")
        turns = None
        if self.turn_deg is not None:
            turns = {
                d: self.run(policy, SMALL_ROLL_DEG, turn_deg=d)
                for d in (self.turn_deg, -self.turn_deg)
            }
        ok, why = meets_targets(small, large, self.lqr_large, self.min_rate, turns, self.speeds)
        out = dict(
            solved=ok,
            small=small,
            large=large,
            lqr_large=list(self.lqr_large),
            small_survived=small_survived,
            large_survived=large_survived,
            why=why,
        )
        if turns is not None:
            out["turns"] = {f"{d:+g}": r for d, r in turns.items()}
            out["speeds"] = list(self.speeds)
        return out


def state_kwargs(kw: dict) -> dict:
    """The task keywords ``kw`` for a baseline, which reads the state: on a task observed by
    an IMU the same task observing the state, so that it rides the same episodes (what is
    observed moves nothing), its sensor levels dropped where they are given per IMU entry.
    With sensor offsets (``obs_bias``) the episodes' later draws (headings, actuators,
    pushes) differ all the same: the state has fewer entries to draw an offset for."""
    if kw.get("observation", "state") == "state":
        return dict(kw)
    return {
        k: v
        for k, v in kw.items()
        if k != "observation" and not (k in ("obs_noise", "obs_bias") and np.ndim(v) > 0)
    }


def live_policy(model, frame_stack: int = 1, env_kwargs: dict | None = None):
    """The policy of a model that is still training, as ``load_policy`` would give it: its
    VecNormalize (the training one: its current statistics, read, not updated) and
    deterministic actions."""
    return SB3Policy(
        model,
        model.get_vec_normalize_env(),
        name="training",
        frame_stack=frame_stack,
        env_kwargs=env_kwargs,
    )


def _callback_base():
    from stable_baselines3.common.callbacks import BaseCallback

    return BaseCallback


class SolveCallback(_callback_base()):
    """Every ``every`` env steps, apply ``check`` (a ``SolveCheck``) to the training policy;
    record each check (steps, wall-clock seconds since training started, of which the checks'
    own, the rates) in ``run_dir/solve.json``; ``solved_at`` is the first check that passed
    (steps, seconds of training without the checks). With ``stop=True`` training stops there.
    The model of the best check so far (fewest cells missing their target) is kept in
    ``run_dir/solve_best/`` (``model.zip`` and its statistics). A resumed run keeps the
    earlier checks up to the step it resumes from.
    """

    def __init__(
        self,
        check: SolveCheck,
        every: int,
        run_dir=None,
        stop: bool = False,
        env_kwargs: dict | None = None,
        frame_stack: int = 1,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        self.check, self.every, self.stop = check, int(every), bool(stop)
        self.run_dir = None if run_dir is None else Path(run_dir)
        self.policy_kwargs, self.frame_stack = env_kwargs, frame_stack
        self.history: list[dict] = []
        self.solved_at: dict | None = None
        self.best: dict | None = None
        self._last = 0
        self._t0 = None
        self._check_seconds = 0.0

    def _on_training_start(self) -> None:
        self._t0 = time.perf_counter()
        self._last = self.num_timesteps
        self._keep_earlier_checks()

    def _keep_earlier_checks(self) -> None:
        """A resumed run (``num_timesteps`` > 0) keeps the checks its ``solve.json`` holds up
        to the step it resumes from, when they were made the same way; their seconds count
        from the start of their own part of the training."""
        path = None if self.run_dir is None else self.run_dir / SOLVE_JSON
        if not self.num_timesteps or path is None or not path.is_file():
            return
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError):
            return
        same = (
            old.get("env_id") == self.check.env_id
            and old.get("episodes") == self.check.episodes
            and old.get("seed") == self.check.seed
            and old.get("speeds") == list(self.check.speeds)
            and old.get("every") == self.every
        )
        if not same:
            return
        self.history = [r for r in old.get("history", []) if r["steps"] <= self.num_timesteps]
        self.solved_at = next((r for r in self.history if r.get("solved")), None)
        best = old.get("best")
        if best is not None and best["steps"] <= self.num_timesteps:
            self.best = best

    def _on_step(self) -> bool:
        if self.num_timesteps - self._last < self.every:
            return True
        self._last = self.num_timesteps
        t = time.perf_counter()
        out = self.check(live_policy(self.model, self.frame_stack, self.policy_kwargs))
        self._check_seconds += time.perf_counter() - t
        wall = time.perf_counter() - self._t0
        rec = dict(
            steps=int(self.num_timesteps),
            seconds=wall,
            train_seconds=wall - self._check_seconds,
            **out,
        )
        self.history.append(rec)
        if out["solved"] and self.solved_at is None:
            self.solved_at = rec
        if self.run_dir is not None and (
            self.best is None or len(out["why"]) < len(self.best["why"])
        ):
            # The best check so far (fewest missed cells), kept: PPO's deterministic policy
            # can lose a speed between two checks.
            from .callbacks import save_model_and_stats

            self.best = rec
            save_model_and_stats(self.model, self.run_dir / BEST_DIR / "model.zip")
        if self.verbose:
            print(
                f"solve check at {rec['steps']} steps: "
                f"{'solved' if out['solved'] else '; '.join(out['why'][:2])}",
                flush=True,
            )
        self._write()
        return not (self.stop and out["solved"])

    def _write(self):
        if self.run_dir is None:
            return

        data = dict(
            env_id=self.check.env_id,
            episodes=self.check.episodes,
            seed=self.check.seed,
            speeds=list(self.check.speeds),
            every=self.every,
            solved_at=self.solved_at,
            best=self.best,
            history=self.history,
        )
        atomic_write(self.run_dir / SOLVE_JSON, lambda p: p.write_text(json.dumps(data, indent=1)))
