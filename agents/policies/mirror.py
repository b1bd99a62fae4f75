"""Left-right symmetric PPO policies: ``--hyperparams '{"policy": "MirrorMlpPolicy"}'``.

The bicycle is symmetric about its plane (its parameters have no xy or yz products of
inertia, and ``BicycleParameters.sample`` draws none), and so is every task: mirroring a
state (roll, steer, their rates, the heading, the lateral position negated) mirrors its
whole future when the steer torque is negated too. The optimal policy is therefore odd in
the mirrored observations for the steer torque and even for the wheel torque. An MLP
trained by PPO is neither: the shipped policies command a steady steer torque of 0.01-0.23
of the limit from the upright, straight state, which the heading loop must hold off with a
standing heading error, and at the lowest speeds it does not.

``MirrorActorCriticPolicy`` is SB3's ``ActorCriticPolicy`` whose action mean and value are
the averages over an observation and its mirror image:

    mean(x) = (f(x) + Ma f(Mo x)) / 2,        value(x) = (v(x) + v(Mo x)) / 2,

with Mo, Ma the diagonal sign matrices of ``obs_signs`` and ``act_signs``: equivariant (and
the value invariant) by construction, whatever the weights, to rounding (the two halves of
a batch may take different paths through torch's matrix products: ~1e-9 of the limit), so
straight upright running at the commanded heading gets no steer torque. The
mirror acts on the normalised observation, so VecNormalize must keep the odd
observations' means at zero (``MirrorRunningMeanStd``: each batch counted with its mirror
image); then the policy is equivariant in the raw observations too. The network's tensors
are those of ``MlpPolicy``, so the safe format stores them the same way, with the class
named ``MirrorMlpPolicy`` and the signs among its keywords.
"""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecNormalize, unwrap_vec_wrapper

from ..tasks import obs_names_of
from .algos import MIRROR_POLICY

__all__ = [
    "MIRROR_POLICY",
    "MirrorActorCriticPolicy",
    "MirrorMlpPolicy",
    "MirrorCallback",
    "MirrorRunningMeanStd",
    "ODD_OBS",
    "EVEN_OBS",
    "ACTION_SIGNS",
    "obs_signs",
    "mirror_normalizer",
]

#: Observations that change sign in the mirror image (``curvature*`` too).
ODD_OBS = frozenset(
    {
        "roll",
        "steer",
        "roll_rate",
        "steer_rate",
        "yaw_rate",
        "heading_error",
        "course_heading_error",
        "lateral_error",
        "heading_error_integral",
        "gyro_x",
        "gyro_z",
        "accel_y",
    }
)
#: Observations the mirror leaves alone.
EVEN_OBS = frozenset(
    {
        "speed",
        "target_speed",
        "speed_error",
        "progress",
        "weave_speed",
        "steer_limit",
        "wheelbase",
        "trail",
        "total_mass",
        "speed_error_integral",
        "gyro_y",
        "accel_x",
        "accel_z",
    }
)
#: The actions' signs in the mirror image: (steer torque, wheel torque).
ACTION_SIGNS = (-1.0, 1.0)


def obs_signs(names, frame_stack: int = 1) -> list[float]:
    """The mirror's sign (-1 or 1) of each observation named in ``names``, repeated for a
    stack of ``frame_stack`` observations; ValueError for a name it does not know."""
    out = []
    for n in names:
        if n in ODD_OBS or n.startswith(("curvature", "action_steer_")):
            out.append(-1.0)
        elif n in EVEN_OBS or n.startswith("action_wheel_"):
            out.append(1.0)
        else:
            raise ValueError(
                f"observation {n!r}: its mirror image is not known (odd: "
                f"{', '.join(sorted(ODD_OBS))}, curvature*, action_steer_*; even: "
                f"{', '.join(sorted(EVEN_OBS))}, action_wheel_*)"
            )
    return out * int(frame_stack)


def _signs(x, n: int, what: str) -> list[float]:
    s = [float(v) for v in x]
    if len(s) != n or any(v not in (-1.0, 1.0) for v in s):
        raise ValueError(f"{what} must be {n} signs (-1 or 1), got {list(x)!r}")
    return s


class MirrorActorCriticPolicy(ActorCriticPolicy):
    """``ActorCriticPolicy`` averaged over each observation and its mirror image (module
    docstring). ``obs_signs`` (one per observation) and ``act_signs`` (one per action) say
    which numbers the mirror negates."""

    def __init__(
        self,
        observation_space,
        action_space,
        lr_schedule,
        *args,
        obs_signs=None,
        act_signs=ACTION_SIGNS,
        **kwargs,
    ):
        super().__init__(observation_space, action_space, lr_schedule, *args, **kwargs)
        if obs_signs is None and not self._signs_later:
            raise ValueError("MirrorMlpPolicy needs obs_signs, one per observation")
        self.act_signs = _signs(act_signs, int(np.prod(action_space.shape)), "act_signs")
        # Plain tensors, not buffers: the state_dict stays MlpPolicy's.
        self._ma = th.tensor(self.act_signs, dtype=th.float32)
        self.obs_signs, self._mo = None, None
        if obs_signs is not None:
            self.set_obs_signs(obs_signs)

    #: Whether ``obs_signs`` may come after construction (``MirrorMlpPolicy``).
    _signs_later = False

    def set_obs_signs(self, obs_signs) -> None:
        """The mirror's sign of each observation (-1 or 1)."""
        self.obs_signs = _signs(obs_signs, int(np.prod(self.observation_space.shape)), "obs_signs")
        self._mo = th.tensor(self.obs_signs, dtype=th.float32)

    def _get_constructor_parameters(self) -> dict:
        data = super()._get_constructor_parameters()
        data.update(obs_signs=list(self.obs_signs), act_signs=list(self.act_signs))
        return data

    def _mean_and_value(self, obs):
        if self._mo is None:
            raise RuntimeError(
                "MirrorMlpPolicy has no obs_signs yet: give them to the "
                "constructor, or train with MirrorCallback (it reads them off "
                "the task at the start of training)"
            )
        n = obs.shape[0]
        x = self.extract_features(obs)  # flattened, as float
        both = th.cat([x, x * self._mo.to(x.device)], dim=0)
        latent_pi, latent_vf = self.mlp_extractor(both)
        mean, value = self.action_net(latent_pi), self.value_net(latent_vf)
        mean = 0.5 * (mean[:n] + self._ma.to(x.device) * mean[n:])
        return mean, 0.5 * (value[:n] + value[n:])

    def _distribution(self, mean):
        return self.action_dist.proba_distribution(mean, self.log_std)

    def forward(self, obs, deterministic: bool = False):
        """(actions, values, log-probabilities), as ``ActorCriticPolicy.forward``."""
        mean, values = self._mean_and_value(obs)
        distribution = self._distribution(mean)
        actions = distribution.get_actions(deterministic=deterministic)
        log_prob = distribution.log_prob(actions)
        return actions.reshape((-1, *self.action_space.shape)), values, log_prob

    def evaluate_actions(self, obs, actions):
        """(values, log-probabilities, entropy) of ``actions``, for PPO's loss."""
        mean, values = self._mean_and_value(obs)
        distribution = self._distribution(mean)
        return values, distribution.log_prob(actions), distribution.entropy()

    def get_distribution(self, obs):
        """The action distribution at ``obs`` (what ``predict`` samples or takes the mode of)."""
        return self._distribution(self._mean_and_value(obs)[0])

    def predict_values(self, obs):
        """The symmetrised value estimate at ``obs``."""
        return self._mean_and_value(obs)[1]


class MirrorMlpPolicy(MirrorActorCriticPolicy):
    """``MirrorActorCriticPolicy`` by the class path rl-baselines3-zoo imports
    (``policy: cpa_gym_agents.policies.mirror.MirrorMlpPolicy``): the zoo builds it without
    ``obs_signs``, and ``MirrorCallback`` gives it the task's at the start of training."""

    _signs_later = True


class MirrorCallback(BaseCallback):
    """What train.py does for ``policy: MirrorMlpPolicy``, as an SB3 callback for
    rl-baselines3-zoo (``callback: cpa_gym_agents.policies.mirror.MirrorCallback``): at the
    start of training, before the first observation is normalised, the policy gets the
    mirror's sign of each of the task's observations and VecNormalize mirrored statistics."""

    def _on_training_start(self) -> None:
        venv = self.model.get_env()
        names = obs_names_of(venv.get_attr("cfg", [0])[0])
        signs = obs_signs(names)
        policy = self.model.policy
        if not isinstance(policy, MirrorActorCriticPolicy):
            raise TypeError(f"MirrorCallback needs a MirrorMlpPolicy, got {type(policy).__name__}")
        n_obs = int(np.prod(policy.observation_space.shape))
        if n_obs % len(signs):
            raise ValueError(
                f"the policy sees {n_obs} numbers, not a stack of the task's "
                f"{len(signs)} observations {names}"
            )
        if policy.obs_signs is None:
            policy.set_obs_signs(signs * (n_obs // len(signs)))
            # The model saves (and load rebuilds the policy from) its policy_kwargs.
            self.model.policy_kwargs["obs_signs"] = list(policy.obs_signs)
        normalizer = unwrap_vec_wrapper(venv, VecNormalize)
        if normalizer is not None and not isinstance(normalizer.obs_rms, MirrorRunningMeanStd):
            mirror_normalizer(normalizer, signs)

    def _on_step(self) -> bool:
        return True


class MirrorRunningMeanStd(RunningMeanStd):
    """VecNormalize's observation statistics with every batch counted together with its
    mirror image: the odd observations' means are exactly zero (set, not only rounded), so
    normalising commutes with the mirror."""

    def __init__(self, signs, epsilon: float = 1e-4):
        signs = np.asarray(signs, dtype=np.float64)
        super().__init__(epsilon=epsilon, shape=signs.shape)
        self.signs = signs

    def update(self, arr) -> None:
        """Count the batch ``arr`` and its mirror image."""
        arr = np.asarray(arr, dtype=np.float64)
        super().update(np.concatenate([arr, arr * self.signs], axis=0))
        self.mean[self.signs < 0] = 0.0


def mirror_normalizer(vec_normalize, signs) -> None:
    """Give ``vec_normalize`` (a fresh VecNormalize) mirrored observation statistics."""
    if getattr(vec_normalize, "norm_obs", False):
        vec_normalize.obs_rms = MirrorRunningMeanStd(signs)
