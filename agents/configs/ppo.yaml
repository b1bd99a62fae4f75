# rl-baselines3-zoo layout: one block per environment id.
CPABicycle-v0:
  n_envs: 16
  n_timesteps: 600000
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: true, clip_obs: 10.0}
  n_steps: 256
  batch_size: 1024
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 3.0e-4
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs: {net_arch: [64, 64], log_std_init: -1.0}

# Full-range task (targets from the steer-only limit to 0.95 x weave, +-20 deg starts):
# a wider network, a smaller initial action noise and 5x the steps of CPABicycle-v0.
CPABicycleFullRange-v0:
  n_envs: 16
  n_timesteps: 3000000
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: true, clip_obs: 10.0}
  n_steps: 256
  batch_size: 1024
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 3.0e-4
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs: {net_arch: [256, 256], log_std_init: -1.5}

# The -v1 tasks (a commanded heading, observed as heading_error). CPABicycle-v1: the -v0
# recipe. CPABicycleFullRange-v1: recipe fast-lin-mirror of
# agents/configs/recipes/full_range.yaml (found by `python -m cpa_gym_agents search`, judged
# over seeds by `python -m cpa_gym_agents seeds`; docs/agents.md): 64 envs x 16 steps, 8
# minibatches of 128, 3 epochs, 64 x 64, the learning rate decaying linearly from 2e-3 to 0
# over the 1M budget (the schedule follows --timesteps), and the left-right symmetric policy
# (cpa_gym_agents.policies.mirror), named by the class path and callback rl-baselines3-zoo
# imports; train.py reads them as MirrorMlpPolicy, checks the targets every 100k steps and
# stops at the first check passed (--solve-every).
CPABicycle-v1:
  n_envs: 16
  n_timesteps: 600000
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: true, clip_obs: 10.0}
  n_steps: 256
  batch_size: 1024
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 3.0e-4
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs: {net_arch: [64, 64], log_std_init: -1.0}

CPABicycleFullRange-v1:
  n_envs: 64
  n_timesteps: 1000000
  policy: cpa_gym_agents.policies.mirror.MirrorMlpPolicy
  callback: cpa_gym_agents.policies.mirror.MirrorCallback
  normalize: {norm_obs: true, norm_reward: true, clip_obs: 10.0}
  n_steps: 16
  batch_size: 128
  n_epochs: 3
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: lin_2.0e-3
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs: {net_arch: [64, 64], log_std_init: -1.5}

# CPABicycleRealistic-v1: the full-range recipe with half its learning rate and four times its
# budget, meant to start from a trained full-range policy (--init-from): the actuators, the
# sensors and the pushes are drawn per episode (TRAINING_ENV_KWARGS).
CPABicycleRealistic-v1:
  n_envs: 64
  n_timesteps: 4000000
  policy: cpa_gym_agents.policies.mirror.MirrorMlpPolicy
  callback: cpa_gym_agents.policies.mirror.MirrorCallback
  normalize: {norm_obs: true, norm_reward: true, clip_obs: 10.0}
  n_steps: 16
  batch_size: 128
  n_epochs: 3
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: lin_1.0e-3
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs: {net_arch: [64, 64], log_std_init: -1.5}

# The path task: the full-range recipe, started from the shipped full-range policy
# (train.py --init-from agents/pretrained/base/full-range; agents/pretrained/path/meta.json),
# with gamma 0.995: at 0.8 m/s getting back onto a course takes seconds, longer than the
# 2 s horizon of gamma 0.99.
CPABicyclePath-v0:
  n_envs: 16
  n_timesteps: 2000000
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: true, clip_obs: 10.0}
  n_steps: 256
  batch_size: 1024
  n_epochs: 10
  gamma: 0.995
  gae_lambda: 0.95
  learning_rate: lin_1.0e-4
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs: {net_arch: [256, 256], log_std_init: -1.5}
