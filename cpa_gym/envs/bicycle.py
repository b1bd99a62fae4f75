"""``CPABicycle-v1`` (and ``-v0``): balance the CPA bicycle at a target speed below its
self-stable speed, on a commanded heading.

The task configuration is ``TaskConfig`` (``task.py``), the compiled step ``compiled.py``,
the episode arrays ``BatchCore`` (``core.py``); this module is the single-environment front
end, a ``BatchCore`` of one row, so it reproduces the vector environments bit for bit.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike

from ..integrate import DEFAULT_DT
from ..model.bicycle import CPABicycle, X, Y
from .compiled import F_SPEED
from .core import BatchCore, as_actions
from .task import TaskConfig

if TYPE_CHECKING:
    from .render import BicycleRenderer

__all__ = ["CPABicycleEnv"]


class CPABicycleEnv(gym.Env):
    """
    ## Description

    The Constant Pitch Angle (CPA) bicycle of the thesis: a rear wheel shaped like a ring
    torus and a spherical front wheel, so the rear frame keeps a constant pitch and the
    no-slip constraints are explicit. The model is the validated nonlinear one of
    ``cpa_gym.model`` (three degrees of freedom, roll ``alpha``, steer ``psi`` and rear-wheel
    angle ``chi``, plus the kinematic ``x``, ``y``, heading ``theta`` and front-sphere angle),
    integrated with a compiled fixed-step Runge-Kutta method (``integrator``, default
    Verner's 8th order, one step per control period; ``cpa_gym.integrate``).

    Above its *weave speed* the upright bicycle balances itself; below it, it falls over.
    The task is to **balance the bicycle at a target forward speed below the weave speed,
    riding straight on a commanded heading** (`CPABicycle-v1`; `-v0` has no heading),
    using a steer torque and a rear-wheel drive torque. Each episode draws its own target.
    Straight upright running is the motion whose loss of stability defines the weave speed;
    a steady turn is another equilibrium, and without a heading a policy can stay upright
    by riding circles.
    Riding faster than the weave speed (where balancing is free) is not rewarded: the reward
    favours the target speed, and ``info["weave_speed"]`` lets an evaluation check that the
    speed stayed below it.

    ## Action Space

    A `ndarray` with shape `(2,)`, `Box(-1, 1, (2,), float32)`, scaled to torques:

    | Num | Action                                         | Torque at +1 (N m)                  |
    |-----|------------------------------------------------|-------------------------------------|
    | 0   | steer torque (positive turns the bars left)    | `max_steer_torque` (default 1.0)    |
    | 1   | rear-wheel drive torque (positive forward)     | `max_wheel_torque` (default 0.5)    |

    A zero action is zero torque. Values outside [-1, 1] are clipped; a non-finite action, or
    one of the wrong shape, raises `ValueError`.

    Default limits, checked on the thesis bike (weave speed 4.08 m/s) with a steer-torque-only
    LQR on `cpa_gym.analysis.linear.linearize` (Q = diag(10, 1, 1, 0.1) on roll, steer and
    their rates, R = 1 on the torque in N m) plus a proportional speed loop: from the worst
    corner of the default initial perturbations, the peak steer torque is 0.48 N m at the
    slowest default target (0.6 x weave) and 0.44 N m at the fastest, so 1 N m leaves a
    factor of two (and lets the same LQR catch a free fall at 0.6 x weave until about 19
    degrees of lean). A rear-wheel torque of 1 N m accelerates the bicycle by 1.69 m/s^2;
    the model has no rolling resistance, so holding speed costs nearly nothing (the LQR
    run needs 0.01 N m) and 0.5 N m (0.85 m/s^2) crosses the whole default speed range in
    under 2 s.

    ## Observation Space

    A `ndarray` with shape `(9,)` (`(8,)` in `-v0`: no heading error), `float32`, what a
    real bicycle could sense (IMU, steer encoder, wheel encoder, compass):

    | Num | Observation                                   | Unit  | Min             | Max          |
    |-----|-----------------------------------------------|-------|-----------------|--------------|
    | 0   | roll `alpha` (positive leaning left)          | rad   | -pi/2           | pi/2         |
    | 1   | steer `psi` (positive left)                   | rad   | -pi/2           | pi/2         |
    | 2   | roll rate                                     | rad/s | -20             | 20           |
    | 3   | steer rate                                    | rad/s | -50             | 50           |
    | 4   | forward speed `(R + r cos alpha) chi_dot`     | m/s   | -v_max          | v_max        |
    | 5   | target speed                                  | m/s   | 0               | v_max        |
    | 6   | speed error (speed - target)                  | m/s   | -v_max          | v_max        |
    | 7   | yaw (heading) rate `theta_dot`                | rad/s | -20             | 20           |
    | 8   | heading error `theta - command`, in (-pi, pi] | rad   | -pi             | pi           |

    With `observe_params=True` five more entries follow (from Num 9; from 8 in `-v0`),
    constant over an episode and noise-free: a summary of the bicycle ridden
    (`cpa_gym.envs.task.PARAM_OBS_NAMES`):

    | Num | Observation                                   | Unit  | Min             | Max          |
    |-----|-----------------------------------------------|-------|-----------------|--------------|
    | 9   | its weave speed                               | m/s   | 0               | v_max        |
    | 10  | its steer-only balancing limit                | m/s   | 0               | v_max        |
    | 11  | its wheelbase                                 | m     | 0               | 4 x nominal  |
    | 12  | its trail                                     | m     | -4 x nominal    | 4 x nominal  |
    | 13  | its total mass                                | kg    | 0               | 4 x nominal  |

    With `observation="imu"` the roll, roll rate and yaw rate give way to an inertial unit
    on the rear frame at its mass centre (`cpa_gym.envs.observation`), in the rear wheel
    plane's axes (x forward, y left along the axle, z up in the plane): Num 0-2 the gyro
    (the frame's angular velocity, rad/s; bounds 20), 3-5 the accelerometer (the specific
    force, m/s^2; bounds 4 g), then steer, steer rate, speed, target speed, speed error and
    the heading error as above: `(12,)`, `(11,)` without a commanded heading.

    `v_max = 2 * max(weave speed, speed_range[1])` (8.16 m/s for the thesis bike), twice
    that with `param_spread > 0`.
    Observations are clipped into these bounds, so they always lie in the space. With
    `obs_noise`, independent Gaussian noise (standard deviation per component, or one
    scalar for all) is added before clipping: each step's from a stream whose key the
    episode draws from `self.np_random` at `reset` (`cpa_gym.envs.streams`), so vector and
    single environments agree and nothing later depends on the episode's length.

    ## Rewards

    Per step, with `e = (speed - target) / target`, `a` the clipped action, `h` the
    heading error (observation 8):

        r = 1 + reward_speed + reward_roll + reward_effort + reward_upright + reward_heading
        reward_speed   = -speed_reward_weight * (1 - exp(-(e / speed_tolerance)^2))
        reward_roll    = -roll_cost_weight * (alpha / max_roll)^2
        reward_effort  = -ctrl_cost_weight * |a|^2
        reward_upright = -upright_cost_weight * (1 - exp(-(alpha / s_up)^2)),
                         s_up = upright_scale * max(1, target / upright_speed)  (0: off)
        reward_heading = -heading_cost_weight * (2 - exp(-(h / heading_scale)^2)
                                                   - exp(-(h / (6 heading_scale))^2)) / 2

    The heading term (`-v1`: weight 0.5, `heading_scale` 5 degrees; absent in `-v0`) is the
    mean of two Gaussian wells: the narrow one makes a few degrees off the command cost as
    much as a few degrees of lean (5 degrees: 0.17), the wide one (30 degrees) pulls back
    from tens of degrees off (15 degrees: 0.31, 30: 0.41, 45: 0.47; half a turn: 0.5), where
    a narrow well alone would be flat and give a policy nothing to follow.

    The upright term is off by default (`upright_cost_weight = 0`); it is a shaping term
    for training, which punishes a small steady lean (5 degrees costs 63 % of its weight)
    where the roll term barely does. With `upright_speed` set (default 0, off), the lean it
    tolerates grows in proportion to the target above that speed: a steady turn at yaw rate
    w leans by atan(w v / g), so a fixed scale would make a turn cost more the faster the
    bicycle rides (at 3.5 m/s a 45 degree turn within 2 s needs about 8 degrees of lean,
    at 0.8 m/s under 2). With the default weights (0.5, 0.1, 0.25, 0.025)
    `r` lies in [0.2, 1]: 1 for
    balancing upright at the target speed without effort; a 10 % speed error costs 0.32 of
    it and a large error 0.5 (riding at the weave speed from a target at 0.6 x weave halves
    the return), a 10 degree lean about 0.012, full torques 0.05. Every surviving step is
    worth more than falling, and the terminating step (capsize or singularity) earns 0 (its
    three terms in `info` still describe the last accepted state). The maximum return is
    500 over the default 10 s.

    ## Commanded heading (`-v1`)

    Every episode has a commanded heading: by default the heading at reset (0: ride
    straight on), or the reset option `target_heading` (rad, absolute, the frame of
    `info["heading"]`). With `heading_command="random"` (for training turns) a new command
    is drawn from the episode's generator every `heading_interval` seconds (rounded to
    whole control steps), uniform within +-`heading_range` of the current one; the draws
    come after everything else a reset draws, so the rest of the episode is that of
    `"hold"`. `heading_command=None` is the `-v0` task.

    ## Starting State

    Upright straight running at the target speed (`chi_dot = v / (R + r)`), `x = y = theta
    = 0`, with roll and steer uniform in `[-init_roll, init_roll]` and `[-init_steer,
    init_steer]` (default 3 degrees each) and their rates uniform in `[-init_roll_rate,
    init_roll_rate]`, `[-init_steer_rate, init_steer_rate]` (default 5 degrees/s each). The
    target speed is uniform in `speed_range`, by default `[0.6, 0.95] x` the weave speed of
    the chosen parameters and steering axis (from `cpa_gym.model.linear.characteristic_speeds`,
    converted with `(R + r) chi_dot`: the thesis bike's weave speed is 68.0 rad/s = 4.08 m/s,
    so targets lie in [2.45, 3.88] m/s).

    ## The full-range task

    `CPABicycleFullRange-v1` (`-v0` without the heading) is this environment with
    `speed_range="full"`: targets from
    the steer-only balancing limit (the lowest speed at which the minimum-energy steer
    controller catches a 5 degree lean with at most `max_steer_torque`; 0.551 m/s for the
    thesis bike) up to 0.95 x the weave speed (3.876 m/s), both computed for the chosen
    parameters, drawn log-uniformly (`target_distribution="log-uniform"`: the bicycle's
    time scales change by factors of speed, so each factor gets the same share of episodes,
    and the hard low speeds are not a small corner), and `init_roll` = 20 degrees: a rider
    letting go at a lean, not a nudge. Steer and rates start as in `CPABicycle-v0` (3
    degrees, 5 degrees/s): a larger steer offset at low speed is a turn, not a
    perturbation, and the roll already carries the hard part. Its reward adds the upright
    term (`upright_cost_weight=0.3`), because this task is judged on riding upright, and
    `CPABicycle-v0`'s roll term lets a policy lean 10 degrees for almost nothing.
    Dynamics, torque limits and time limit are `CPABicycle-v0`'s.

    ## Randomised bicycles

    With `param_spread=s > 0` every episode rides its own bicycle: `reset` draws
    `BicycleParameters.sample(rng, s, base=params)` from the episode's generator (each mass,
    centre-of-mass position, inertia tensor, the wheelbase, caster, R and r scaled by its
    own factor in [1 - s, 1 + s]) *before* the target, and the named speed ranges follow that
    bicycle's own weave speed and steer-only limit (`cpa_gym.model.speeds`, compiled; a
    reset on a drawn bicycle takes 0.37-0.65 ms, `benchmarks/bench_resets.py`). A bicycle
    that is never self-stable below 300 rad/s (about half of a +-20 % population), whose
    named range is empty, or whose speeds exceed the
    observation bounds is redrawn from the same stream (`TaskConfig.draw_bicycle`).
    `info["params"]` is the bicycle as a plain dict (`BicycleParameters.to_dict`'s keys,
    tensors as tuples), `info["weave_speed"]` its weave speed. In the vector environments
    every row has its own parameter vector inside the one compiled step, and row i still
    reproduces the single environment seeded with s + i bit for bit. `param_spread=0` (the
    default) draws nothing and is the fixed-bicycle task, bit for bit.

    ## Episode End

    1. Termination (`reason = "capsize"`): `|alpha| > max_roll` (default 45 degrees). In a
       free fall at the slowest default target, the saturated LQR above can no longer
       catch the bicycle once it leans past about 19 degrees (24 with 2 N m), so a bicycle
       falling through 45 degrees is down; 45 degrees is also the largest lean of hard
       cornering, and it stays well inside the model's domain (`|alpha| < 90` degrees;
       constraint margin >= 0.5 at zero steer). (From *rest*, the strong steer authority of
       this small bicycle can right even a 43 degree lean, so 45 degrees never cuts off a
       recoverable start.)
    2. Termination (`reason = "singular"`): the constraint margin
       `min(a_hat / w, cos^2(front camber))` falls below `min_margin` (default 0.25, about
       75 degrees of steer when upright). The no-slip constraints are singular at 0 and the
       yaw and front-sphere rates grow like 1 / margin; no bicycle rides there. (A
       non-finite integration result, not seen on the domain, is reported the same way.)
    3. Termination (`reason = "slip"` or `"lift_off"`), only with a `friction` coefficient
       mu (default None: the road holds any force): a wheel's horizontal ground force
       exceeds mu times its normal force, or a normal force is not positive (lift-off is
       checked first). Checked at every stage of the integrator and at the step's end with
       its torques, so a limit crossed inside a step ends the episode in that step; the
       state returned is the step's start where a stage crossed it, else the step's end.
    4. Truncation (`reason = "time_limit"`): `time_limit` simulated seconds (default 10 s,
       500 steps of `dt`). The environment truncates itself; it is registered without a
       `max_episode_steps`, so that the episode length has one home.

    ## Arguments

    ```python
    >>> import gymnasium as gym, cpa_gym
    >>> env = gym.make("CPABicycle-v0", render_mode="rgb_array", obs_noise=0.001)
    >>> obs, info = env.reset(seed=0, options={"alpha": 0.1, "target_speed": 3.0})
    >>> obs.shape, info["target_speed"]
    ((8,), 3.0)

    ```

    {keyword_table}

    A wrong type raises `TypeError` and a bad value `ValueError`, naming the argument.
    `TaskConfig` (`cpa_gym.envs.TaskConfig`) holds these keywords and what follows from them
    (`env.cfg`). `reset(options=...)` may fix any of
    `alpha`, `psi`, `alpha_dot`, `psi_dot`, `chi_dot` (rad, rad/s), `target_speed` (m/s)
    and, in `-v1`, `target_heading` (rad); the others are drawn as usual.

    ## Info

    `state` (the full float64 10-vector `(x, y, theta, chi_f, alpha, psi, chi, alpha_dot,
    psi_dot, chi_dot)`), `energy` (J), `position` (x, y of the rear contact, m), `heading`
    (rad), `speed`, `target_speed`, `weave_speed` (m/s; None if never self-stable), `time`
    (s), the reward terms `reward_speed`, `reward_roll`, `reward_effort`, `reward_upright`
    (0 after `reset`), `params` (the bicycle ridden, a plain dict), in `-v1`
    `target_heading` (the command, rad), `heading_error` (rad, noise-free) and
    `reward_heading`, `contact_forces` (the ground's force on each wheel at its contact, a
    (2, 3) array: rows rear, front; columns the inertial x, y, z; N; at the state returned,
    with the step's torques; after `reset` with none) and `friction_demand` (each wheel's
    |horizontal force| / normal force, (2,): the friction coefficient the road must have for
    the wheel not to slip; inf where the normal force is not positive, a wheel the ground
    would have to hold down), `torques` (the steer and rear-wheel torques acting at the
    state returned, N m: the command of `action_delay` steps ago through the actuators'
    lag and rate limit; zero after `reset`), and on the final step `reason` in {"capsize",
    "singular", "slip", "lift_off", "time_limit"}. The same keys (as arrays over
    sub-environments) in the vector environments; SB3's VecEnv gives the contact keys and
    `torques` in every step's info.

    ## Vectorized environment

    `gym.make_vec("CPABicycle-v0", num_envs=N)` gives `CPABicycleVectorEnv`, one compiled
    call per step for all sub-environments; `cpa_gym.envs.sb3.make_sb3_vec_env` gives the
    same as a Stable-Baselines3 `VecEnv`.

    ## Version History

    * v1: a commanded heading in every episode (`heading_command="hold"`, the heading at
      reset, or the reset option `target_heading`; `"random"` for training turns), the
      observation `heading_error` (9 numbers), the reward term `reward_heading`
      (`heading_cost_weight` 0.5) and `info` keys `target_heading`, `heading_error`,
      `reward_heading`. Dynamics, torques, targets and the rest of the reward are v0's. The
      success measure of `python -m cpa_gym_agents evaluate` judges the heading in both
      versions. Both versions report `contact_forces` and `friction_demand` in `info` (added
      in cpa-gym 0.2.0; nothing else changed).
    * v0: Initial version (`CPABicycle-v0`, `CPABicycleFullRange-v0`); unchanged bit for
      bit since (`tests/test_heading.py`).
    """  # noqa: D400  (Gymnasium's layout: this is the task page, opening with its heading)

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": int(round(1 / DEFAULT_DT))}

    def __init__(self, render_mode: str | None = None, **task_kwargs):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of "
                f"{self.metadata['render_modes']}, got {render_mode!r}"
            )
        self.cfg = self._configure(task_kwargs)
        self.render_mode = render_mode
        self.metadata = dict(self.metadata, render_fps=1.0 / self.cfg.dt)
        self.observation_space = self.cfg.observation_space()
        self.action_space = self.cfg.action_space()
        self.bike = self.cfg.bike
        self.dt = self.cfg.dt
        self.weave_speed = self.cfg.weave_speed
        self._core = self._make_core(self.cfg)
        self._path: list[tuple[float, float]] = []
        self._renderer: BicycleRenderer | None = None

    def _configure(self, task_kwargs):
        """The task's configuration from the keywords (a subclass's task overrides it)."""
        return TaskConfig(**task_kwargs)

    def _make_core(self, cfg):
        return BatchCore(1, cfg)

    # ------------------------------------------------------------------ API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode (Gymnasium's ``reset``); ``options`` as ``RESET_OPTION_KEYS``."""
        super().reset(seed=seed)
        opts = self.cfg.check_options(options)
        core = self._core
        core.rngs[0] = self.np_random  # the env's own generator draws the episode
        core.reset_env(0, None, opts)
        if self.cfg.randomised:  # this episode's bicycle
            ep = core.bikes[0]
            self.bike = CPABicycle(ep.params, self.cfg.steer_axis)
            self.weave_speed = ep.weave_speed
        self._path = [(float(core.states[0, X]), float(core.states[0, Y]))]
        if self.render_mode == "human":
            self.render()
        return core.obs[0].copy(), core.info(0)

    def step(self, action: ArrayLike) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Advance one control period (Gymnasium's ``step``)."""
        core = self._core
        reward, terminated, truncated, reason = core.step_one(as_actions(action, (2,)))
        info = core.info(0)
        if terminated or truncated:
            info["reason"] = reason
        if self.render_mode is not None:
            self._path.append(info["position"])
            if self.render_mode == "human":
                self.render()
        return core.obs[0].copy(), reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """The current frame (``rgb_array``) or draw it in a window (``human``)."""
        if self.render_mode is None:
            gym.logger.warn(
                "render() called without a render_mode; pass render_mode="
                "'rgb_array' or 'human' to the constructor"
            )
            return None
        if self._renderer is None:
            from .render import BicycleRenderer  # pygame: only when something is drawn

            self._renderer = BicycleRenderer(self.render_mode, fps=self.metadata["render_fps"])
        return self._renderer.draw(self._render_data())

    def close(self) -> None:
        """Close the render window, if any."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------ helpers
    def _render_data(self) -> dict:
        cfg, core = self.cfg, self._core
        state = core.states[0]
        return {
            "state": state,
            "params": self.bike.params,
            "path": self._path,
            "speed": float(core.feat[0, F_SPEED]),
            "target_speed": self.target_speed,
            "weave_speed": self.weave_speed,
            "speed_bound": cfg.speed_bound,
            "time": int(core.steps[0]) * cfg.dt,
            "max_roll": cfg.max_roll,
            "front_contact": self.bike.front_contact(state),
        }

    @property
    def state(self) -> np.ndarray:
        """Copy of the full state (10,)."""
        return self._core.states[0].copy()

    @property
    def target_speed(self) -> float:
        """The episode's target speed (m/s)."""
        return float(self._core.targets[0])

    def __getstate__(self):
        """The env's state for pickling, without the renderer."""
        d = self.__dict__.copy()
        d["_renderer"] = None  # pygame surfaces do not pickle; recreated on render()
        return d


CPABicycleEnv.__doc__ = (CPABicycleEnv.__doc__ or "").replace(
    "{keyword_table}", TaskConfig.keyword_table().replace("\n", "\n    ")
)
