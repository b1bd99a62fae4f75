CPABicycle-v0:
  n_envs: 4
  n_timesteps: 200000
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: false, clip_obs: 10.0}
  learning_rate: 1.0e-3
  buffer_size: 300000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.99
  train_freq: 4
  gradient_steps: 2
  noise_type: normal
  noise_std: 0.1
  policy_kwargs: {net_arch: [64, 64]}

# Full-range task: a copy of the CPABicycle-v0 block until it is tuned.
CPABicycleFullRange-v0:
  n_envs: 4
  n_timesteps: 200000
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: false, clip_obs: 10.0}
  learning_rate: 1.0e-3
  buffer_size: 300000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.99
  train_freq: 4
  gradient_steps: 2
  noise_type: normal
  noise_std: 0.1
  policy_kwargs: {net_arch: [64, 64]}

# The -v1 tasks (a commanded heading): the -v0 recipes.
CPABicycle-v1:
  n_envs: 4
  n_timesteps: 200000
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: false, clip_obs: 10.0}
  learning_rate: 1.0e-3
  buffer_size: 300000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.99
  train_freq: 4
  gradient_steps: 2
  noise_type: normal
  noise_std: 0.1
  policy_kwargs: {net_arch: [64, 64]}

CPABicycleFullRange-v1:
  n_envs: 4
  n_timesteps: 200000
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: false, clip_obs: 10.0}
  learning_rate: 1.0e-3
  buffer_size: 300000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.99
  train_freq: 4
  gradient_steps: 2
  noise_type: normal
  noise_std: 0.1
  policy_kwargs: {net_arch: [64, 64]}
