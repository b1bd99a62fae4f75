"""``BatchCore``: N episodes of the CPA bicycle task as (N, ...) arrays, advanced by one
compiled call, and the one function that builds ``info`` from them.

The single environment is a ``BatchCore`` of one row, the Gymnasium vector environment and
the SB3 VecEnv are ``BatchCore``s of N rows; they differ only in how they present the rows
(scalars, next-step autoreset, same-step autoreset). Sub-environment i seeded with s + i
therefore reproduces, bitwise, the single environment seeded with s + i.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, cast

import numba
import numpy as np
from gymnasium.utils import seeding
from numpy.typing import ArrayLike

from .. import threads
from ..checks import count, is_integer
from ..model.bicycle import N_STATE, SINGULAR_EPS, THETA, Status
from .bicycles import param_slices
from .compiled import (
    F_ENERGY,
    F_REWARD,
    F_REWARD_EFFORT,
    F_REWARD_HEADING,
    F_REWARD_ROLL,
    F_REWARD_SPEED,
    F_REWARD_UPRIGHT,
    F_SPEED,
    contact_batch,
    observe,
    observe_heading,
    step_batch,
    step_batch_threaded,
)
from .memory import ObservationMemory
from .observation import ImuObservation
from .pushes import PushSchedule
from .spec import FEATURE_NAMES, HEADING_ERROR, wrap_angle, wrap_float
from .streams import ObservationNoise
from .task import TaskConfig

__all__ = ["BatchCore", "as_actions", "REASONS", "TIME_LIMIT"]

#: ``info["reason"]`` for each way an episode ends.
REASONS = {
    Status.CAPSIZE: "capsize",
    Status.SINGULAR: "singular",
    Status.NONFINITE: "singular",  # not seen on the domain; as singular
    Status.SLIP: "slip",
    Status.LIFT_OFF: "lift_off",
}
TIME_LIMIT = "time_limit"


_F64, _F32 = np.dtype(np.float64), np.dtype(np.float32)
_OK = int(Status.OK)  # comparing an array with the enum member costs 4 us a step


def as_actions(action, shape) -> np.ndarray:
    """``action`` as float64 of ``shape``; ``TypeError``/``ValueError`` saying what is wrong."""
    if type(action) is np.ndarray and action.shape == shape:
        dt = action.dtype  # `is` first: the builtin dtypes are singletons, `==` is slow
        if dt is _F64 or dt is _F32 or dt == _F64 or dt == _F32:
            return action  # fast path: no copy
    try:
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):  # not numbers at all: a wrong type
        raise TypeError(
            f"action must be a numeric array of shape {shape}, got {type(action).__name__}"
        ) from None
    if a.shape != shape:
        raise ValueError(f"action must have shape {shape}, got {a.shape}")
    return a


class BatchCore:
    """N independent episodes of one ``TaskConfig``, advanced together.

    Arrays (row i = sub-environment i): ``states`` (N, 10), ``obs`` (N, n_obs) float32,
    ``feat`` (N, len(FEATURE_NAMES)), ``targets`` (N,), ``headings`` (N,: the commanded
    headings, 0 without a heading task), ``steps`` (N,), ``status`` (N,)."""

    def __init__(
        self,
        num_envs: int,
        cfg: TaskConfig,
        max_episode_steps: int | None = None,
        num_threads: int | None = 1,
    ):
        # A TaskConfig, or a task built on one (the path task's PathConfig).
        if not isinstance(cfg, TaskConfig) and not isinstance(
            getattr(cfg, "task", None), TaskConfig
        ):
            raise TypeError(f"cfg must be a TaskConfig, got {type(cfg).__name__}")
        self.n = n = count("num_envs", num_envs)
        self.num_threads = threads.resolve(num_threads, n)
        self.cfg = cfg
        self.max_steps = cfg.max_steps
        if max_episode_steps is not None:
            self.max_steps = min(self.max_steps, count("max_episode_steps", max_episode_steps))
        self.states = np.zeros((n, N_STATE))
        self.next = np.zeros((n, N_STATE))
        self.status = np.zeros(n, dtype=np.int64)
        self.obs = np.zeros((n, cfg.n_obs), dtype=np.float32)
        self.feat = np.zeros((n, len(FEATURE_NAMES)))
        self.targets = np.ones(n)
        self.headings = np.zeros(n)
        self._heading_first = np.zeros(n)
        self._heading_changes = (
            np.zeros((n, cfg.heading_changes + 1)) if cfg.heading_changes else None
        )
        self.steps = np.zeros(n, dtype=np.int64)
        self.torques = np.zeros((n, 2))
        self._init_actuators(cfg, n)
        # The observations not yet seen (obs_delay steps, oldest first; None without delay).
        d = cfg.obs_delay
        self.obs_queue = np.zeros((n, d, cfg.n_obs), dtype=np.float32) if d else None
        self.memory = ObservationMemory.of(cfg, n)  # the controller's, in the observation
        self.imu = ImuObservation.of(cfg, n)  # observation="imu": its buffers, else None
        # The ground's force on each wheel at the state the last step returned (or reset
        # drew, with no torque yet), and each wheel's friction demand: info's contact keys.
        # Evaluated wherever the model is (SINGULAR_EPS, not the task's min_margin): the step
        # that ends an episode near the singular set still reports its forces.
        self.forces = np.zeros((n, 2, 3))
        self.demand = np.zeros((n, 2))
        self._no_torque = np.zeros((1, 2))
        self._no_push = np.zeros(0)
        self._no_acc = np.zeros((0, 3))
        self.task = cfg.constants.reshape(1)
        # Parameters: one shared row for a fixed bicycle, one row per sub-environment when
        # each episode draws its own (the compiled step takes either).
        self.P = np.array(cfg.p[None, :] if not cfg.randomised else np.tile(cfg.p, (n, 1)))
        self.bikes = [cfg.nominal] * n
        self.weave = np.full(n, cfg.nominal.weave_speed)
        self.param_rows = np.tile(cfg.nominal.flat, (n, 1))  # info["params"], flattened
        self._param_slices = param_slices(cfg.nominal.info)
        # info["params"] over rows, until the next reset
        self._params_view: dict[str, np.ndarray] | None = None
        self.rngs: list[np.random.Generator | None] = [None] * n
        self.seeds: list[int | None] = [None] * n
        self._rows = np.arange(n)
        self.noise = ObservationNoise(n, cfg)  # each row's noise stream and offsets

    def _init_actuators(self, cfg, n: int) -> None:
        """The actuators' state: the commands on their way (up to the largest delay, oldest
        first), the torques acting at the start of the next step (with a lag or a rate
        limit), and the delay and lags: the task's, or each row's own with ``*_range``
        keywords (drawn at reset); and the pushes."""
        self.pending = np.zeros((n, cfg.max_action_delay, 2))
        self.applied = np.zeros((n, 2))
        act = np.array([cfg.actuator_fixed[1]])
        ranged = cfg.actuator_ranges is not None
        self.act = np.tile(act, (n, 1)) if ranged else act
        self.delays = np.full(n if ranged else 1, cfg.action_delay, dtype=np.int64)
        # each row's episode's lateral pushes (N; None: none yet)
        self.pushes = PushSchedule(n) if cfg.has_pushes else None
        self.push = np.zeros(n)  # the push of the step just taken: info["push"]

    # ------------------------------------------------------------------ episodes
    def reset_env(self, i: int, seed: int | None = None, opts: dict | None = None) -> None:
        """Start a new episode in row i (a new generator from ``seed`` if given); ``opts``
        must already be validated (``TaskConfig.check_options``)."""
        rng = self.rngs[i]
        if seed is not None or rng is None:
            rng, self.seeds[i] = seeding.np_random(seed)
            self.rngs[i] = rng
        cfg = self.cfg
        bike, state, target, noise_key = cfg.draw_episode(rng, opts or {})
        first, changes = self._draw_row(i, rng, opts or {})
        if cfg.randomised:
            self.P[i] = bike.p
            self.bikes[i] = bike
            self.weave[i] = bike.weave_speed
            self.param_rows[i] = bike.flat
            self._params_view = None
        self.states[i] = state
        self.targets[i] = target
        self.pending[i] = 0.0
        self.applied[i] = 0.0
        self.torques[i] = 0.0
        self.steps[i] = 0
        self.status[i] = Status.OK
        self.feat[i, F_REWARD:] = 0.0
        if noise_key is not None and self.noise.keys is not None:
            self.noise.keys[i] = noise_key
        nz = self.noise.at(self.steps, 0, slice(i, i + 1))
        obs, lo, hi = self._state_entries()
        if self.imu is not None:
            nz, imu_noise = self.imu.state_noise(nz, slice(i, i + 1)), nz
        observe(self.states[i], bike.p, target, nz[0], lo, hi, obs[i], self.feat[i])
        if cfg.heading_task:
            self._heading_first[i] = self.headings[i] = first
            if changes is not None and self._heading_changes is not None:
                self._heading_changes[i] = changes
            h = HEADING_ERROR
            observe_heading(self.states[i], first, nz[0, h], lo[h], hi[h], obs[i])
        self._contact_at_reset(i)
        if self.imu is not None:
            lo, hi = cfg.obs_low64, cfg.obs_high64
            self.imu.write(self.states, self.P, imu_noise, lo, hi, self.obs, slice(i, i + 1))
        if cfg.observe_params:
            self.obs[i, cfg.n_base_obs :] = cfg.param_observation(bike)
        if self.memory is not None:
            self.memory.reset(i, self.obs)
        self._start_queue(i)

    def _draw_row(self, i: int, rng, opts: dict) -> tuple:
        """Row i's draws after ``draw_episode``, in this order: the observation offsets
        (obs_bias), the commanded headings (returned), the actuators (``*_range``), the
        pushes (``cpa_gym.envs.pushes``)."""
        cfg = self.cfg
        if self.noise.bias is not None:
            self.noise.bias[i] = cfg.draw_bias(rng)
        first, changes = cfg.draw_headings(rng, opts)
        if cfg.actuator_ranges is not None:
            self.delays[i], self.act[i] = cfg.draw_actuators(rng)
        scripted = opts.get("push")
        if self.pushes is None and scripted is not None:
            self.pushes = PushSchedule(self.n)
        if self.pushes is not None:
            self.pushes.reset(i, rng, cfg, scripted)
        self.push[i] = 0.0
        return first, changes

    def _start_queue(self, i: int) -> None:
        """With ``obs_delay``: row i sees its observation at reset until the first step's
        arrives."""
        if self.obs_queue is not None:
            self.obs_queue[i] = self.obs[i]

    def reset_all(
        self, seed: int | list | None = None, options: dict[str, Any] | None = None
    ) -> None:
        """Reset every row: ``seed`` an int (row i gets seed + i), None or one per row; ``options``
        a dict or one per row."""
        n = self.n
        if seed is None or is_integer(seed):
            seeds = [None if seed is None else int(cast(int, seed)) + i for i in range(n)]
        else:
            try:
                seeds = list(cast(Sequence, seed))
            except TypeError:
                raise TypeError(
                    f"seed must be an int, None or a sequence of {n} ints/None, "
                    f"got {type(seed).__name__}"
                ) from None
            if len(seeds) != n:
                raise ValueError(
                    f"seed must be an int, None or a sequence of {n} ints/None, "
                    f"got length {len(seeds)}"
                )
        per_env = self.split_options(options)
        for i in range(n):
            self.reset_env(i, seeds[i], per_env[i])

    def split_options(self, options: dict[str, Any] | None) -> list[dict]:
        """Validated options for every row: scalar values apply to all, (N,) arrays one per
        row. All rows are checked before any is used, so a bad option changes nothing."""
        if options is None:
            return [{}] * self.n
        if not isinstance(options, dict):
            raise TypeError(f"options must be a dict or None, got {type(options).__name__}")
        out: list[dict] = [{} for _ in range(self.n)]
        for k, v in options.items():
            try:
                arr = np.asarray(v) if not isinstance(v, (int, float)) else None
            except (TypeError, ValueError):
                raise ValueError(
                    f"options[{k!r}] must be a scalar or a sequence of {self.n} numbers, got {v!r}"
                ) from None
            if arr is not None and arr.ndim == 1:
                if arr.shape[0] != self.n:
                    raise ValueError(
                        f"options[{k!r}] must be a scalar or have length "
                        f"{self.n}, got shape {arr.shape}"
                    )
                for i in range(self.n):
                    out[i][k] = arr[i].item()
            else:
                for i in range(self.n):
                    out[i][k] = v
        return [self.cfg.check_options(o) for o in out]

    # ------------------------------------------------------------------ dynamics
    def step(self, actions: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance every row; returns (reward, terminated, truncated) as fresh arrays and
        leaves the observations in ``self.obs`` (status in ``self.status``)."""
        self.advance(as_actions(actions, (self.n, 2)))
        terminated = self.status != _OK
        truncated = ~terminated & (self.steps >= self.max_steps)
        return self.feat[:, F_REWARD].copy(), terminated, truncated

    def step_one(self, action: np.ndarray) -> tuple[float, bool, bool, str]:
        """``step`` of a one-row core on a checked (2,) action, as Python scalars: (reward,
        terminated, truncated, reason; "" while the episode goes on). The single
        environment's step: the same flags and reason as ``step`` and ``reasons`` give row
        0, read from scalars (their array operations cost more than the compiled step's
        observation and reward together)."""
        self.advance(action.reshape(1, 2))
        reward = float(self.feat[0, F_REWARD])
        status = int(self.status[0])
        if status != _OK:
            return reward, True, False, REASONS[Status(status)]
        if int(self.steps[0]) >= self.max_steps:
            return reward, False, True, TIME_LIMIT
        return reward, False, False, ""

    def advance(self, a: np.ndarray) -> None:
        """The compiled step on float (N, 2) actions ``a`` (which counts the step), then the
        state swap (no flags: ``step`` and ``step_one`` compute them)."""
        cfg = self.cfg
        noise = self.noise.at(self.steps, 1)  # the noise of the step's end, with the offsets
        obs, lo, hi = self._state_entries()
        if self.imu is not None:
            noise, imu_noise = self.imu.state_noise(noise), noise
        if self._heading_changes is not None:  # the command of the step's end
            k = np.minimum(self.steps + 1, cfg.max_steps) // cfg.heading_steps
            self.headings = self._heading_first + self._heading_changes[self._rows, k]
        push = self._no_push if self.pushes is None else self.pushes.at(self.steps, cfg)
        step = step_batch
        if self.num_threads > 1:
            numba.set_num_threads(self.num_threads)  # per calling thread (numba's rule)
            step = step_batch_threaded
        if not step(
            self.states,
            a,
            self.P,
            cfg.tableau.A,
            cfg.tableau.b,
            self.task,
            self.targets,
            self.headings,
            noise,
            lo,
            hi,
            self.next,
            self.status,
            self.steps,
            obs,
            self.feat,
            self.torques,
            self.applied,
            self.pending,
            self.delays,
            self.act,
            push,
        ):
            bad = int(np.flatnonzero(self.status == Status.BAD_ACTION)[0])
            raise ValueError(f"actions must be finite, got {a[bad]} for sub-environment {bad}")
        self.states, self.next = self.next, self.states
        acc = self._no_acc if self.imu is None else self.imu.acc
        contact_batch(
            self.states, self.torques, self.P, SINGULAR_EPS, self.forces, self.demand, push, acc
        )
        if self.imu is not None:
            self.imu.write(self.states, self.P, imu_noise, cfg.obs_low64, cfg.obs_high64, self.obs)
        if push is not self._no_push:
            self.push[:] = push
        self._observed()
        q = self.obs_queue
        if q is not None:  # the policy sees the observation of obs_delay steps ago
            fresh = self.obs.copy()
            self.obs[:] = q[:, 0]
            q[:, :-1] = q[:, 1:]
            q[:, -1] = fresh
        if self.memory is not None:  # of what the policy sees, after the delay
            self.memory.after_step(self.obs, a)

    def _observed(self) -> None:
        """After the step's state and observation, before ``obs_delay`` holds the observation
        back: where a task adds to the observation (the path task's tracking)."""

    def _contact_at_reset(self, i: int) -> None:
        """Row i's contact forces at its drawn state, before any torque acts."""
        P = self.P[i : i + 1] if self.P.shape[0] > 1 else self.P
        contact_batch(
            self.states[i : i + 1],
            self._no_torque,
            P,
            SINGULAR_EPS,
            self.forces[i : i + 1],
            self.demand[i : i + 1],
            self._no_push,
            self._no_acc if self.imu is None else self.imu.acc[i : i + 1],
        )

    def _state_entries(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where the compiled step writes the state's entries, and their bounds: the
        observation itself, or with ``observation="imu"`` its buffer of them."""
        if self.imu is None:
            return self.obs, self.cfg.obs_low64, self.cfg.obs_high64
        return self.imu.state, self.imu.low, self.imu.high

    def reasons(self, terminated: np.ndarray, truncated: np.ndarray) -> np.ndarray:
        """The end reason of each row ("" where the episode goes on)."""
        r = np.full(self.n, "", dtype=object)
        for i in np.flatnonzero(terminated):
            r[i] = REASONS[Status(int(self.status[i]))]
        r[truncated] = TIME_LIMIT
        return r

    # ------------------------------------------------------------------ info
    def info(self, row: int | None = None) -> dict:
        """``info`` (keys ``INFO_KEYS``): of every row as arrays over rows, or of one ``row``
        as Python scalars (``state`` a (10,) array, ``position`` an (x, y) tuple), as the
        single environment and SB3's per-env dicts report it. The one place where ``info``
        is built."""
        if row is not None:
            s = self.states[row]
            x, y, heading = s.tolist()[:3]  # one tolist: each numpy call costs
            f = self.feat[row].tolist()
            bike = self.bikes[row]
            return {
                "state": s.copy(),
                "energy": f[F_ENERGY],
                "position": (x, y),
                "heading": heading,
                "speed": f[F_SPEED],
                "target_speed": float(self.targets[row]),
                "weave_speed": bike.weave_speed_info,
                "time": int(self.steps[row]) * self.cfg.dt,
                "reward_speed": f[F_REWARD_SPEED],
                "reward_roll": f[F_REWARD_ROLL],
                "reward_effort": f[F_REWARD_EFFORT],
                "reward_upright": f[F_REWARD_UPRIGHT],
                "params": dict(bike.info),  # floats and tuples: a shallow copy is one
                "contact_forces": self.forces[row].copy(),
                "friction_demand": self.demand[row].copy(),
                "torques": self.torques[row].copy(),
                "push": float(self.push[row]),
                **self._heading_info(row),
            }
        s, f = self.states, self.feat
        weave: np.ndarray | None = self.weave
        if not np.all(np.isfinite(self.weave)):  # never self-stable: no inf reaches info
            w = self.weave
            weave = None if not self.cfg.randomised else np.where(np.isfinite(w), w, np.nan)
        return {
            "state": s.copy(),
            "energy": f[:, F_ENERGY].copy(),
            "position": s[:, :2].copy(),
            "heading": s[:, THETA].copy(),
            "speed": f[:, F_SPEED].copy(),
            "target_speed": self.targets.copy(),
            "weave_speed": None if weave is None else weave.copy(),
            "time": self.steps * self.cfg.dt,
            "reward_speed": f[:, F_REWARD_SPEED].copy(),
            "reward_roll": f[:, F_REWARD_ROLL].copy(),
            "reward_effort": f[:, F_REWARD_EFFORT].copy(),
            "reward_upright": f[:, F_REWARD_UPRIGHT].copy(),
            "params": self._params_info(),
            "contact_forces": self.forces.copy(),
            "friction_demand": self.demand.copy(),
            "torques": self.torques.copy(),
            "push": self.push.copy(),
            **self._heading_info(None),
        }

    def _heading_info(self, row) -> dict:
        """The ``HEADING_INFO_KEYS`` of ``info`` (none without a heading task): the command,
        the noise-free heading error (rad, wrapped to (-pi, pi]) and the heading term."""
        if not self.cfg.heading_task:
            return {}
        if row is not None:
            cmd = float(self.headings[row])
            return {
                "target_heading": cmd,
                "heading_error": wrap_float(float(self.states[row, THETA]) - cmd),
                "reward_heading": float(self.feat[row, F_REWARD_HEADING]),
            }
        cmds = self.headings
        return {
            "target_heading": cmds.copy(),
            "heading_error": wrap_angle(self.states[:, THETA] - cmds),
            "reward_heading": self.feat[:, F_REWARD_HEADING].copy(),
        }

    def _params_info(self) -> dict:
        """``info["params"]`` over rows: each ``BicycleParameters.to_dict`` key as an (N,)
        array, (N, k) for the tensors. Read-only arrays, built again only after a reset
        that drew a new bicycle (copying 18 arrays every step cost more than a small
        batch's physics)."""
        if self._params_view is None:
            rows = self.param_rows
            view = {}
            for k, (a, w) in self._param_slices.items():
                arr = (rows[:, a] if w == 0 else rows[:, a : a + w]).copy()
                arr.setflags(write=False)
                view[k] = arr
            self._params_view = view
        return dict(self._params_view)
