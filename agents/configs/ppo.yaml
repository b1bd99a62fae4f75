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

# The -v1 tasks (a commanded heading, observed as heading_error): the -v0 recipes; for the
# full range with the learning rate decaying linearly to 0 (the zoo's lin_), which solved
# CPABicycleFullRange-v1 for both seeds tried, at 1.75M and 2.5M steps
# (agents/configs/recipes/full_range_long.yaml, recipe today-lin; docs/agents.md).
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
  n_envs: 16
  n_timesteps: 3000000
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: true, clip_obs: 10.0}
  n_steps: 256
  batch_size: 1024
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: lin_3.0e-4
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs: {net_arch: [256, 256], log_std_init: -1.5}

# The path task: the full-range recipe, started from the shipped full-range policy
# (train.py --init-from agents/pretrained/full-range; agents/pretrained/path/meta.json),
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
