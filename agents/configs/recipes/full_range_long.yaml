# The full-range recipes of full_range.yaml with a budget long enough to solve
# CPABicycleFullRange-v1 (3M steps): python -m cpa_gym_agents seeds agents/configs/recipes/full_range_long.yaml
name: full_range_long
env: CPABicycleFullRange-v1
train_env_kwargs: {init_roll: 0.436332, heading_command: random, heading_interval: 5.0,
                   heading_range: 0.785398}
timesteps: 3000000
check: {every: 250000, episodes: 20}
confirm: {episodes: 50}
# Every recipe names its learning rate and network: the rest comes from ppo.yaml's block of
# the task (gamma 0.99, GAE 0.95, clip 0.2, ...), which may change.
recipes:
  today: {n_envs: 16, hyperparams: {n_steps: 256, batch_size: 1024, n_epochs: 10,
                                    learning_rate: 3.0e-4, policy_kwargs: {net_arch: [256, 256], log_std_init: -1.5}}}
  wide: {n_envs: 256, hyperparams: {n_steps: 32, batch_size: 4096, n_epochs: 5,
                                    learning_rate: 3.0e-4, policy_kwargs: {net_arch: [256, 256], log_std_init: -1.5}}}
  # today's rollout and gradient steps per sample, collected by 4x the envs, on a network
  # of half the width (a quarter of the update's multiply-adds)
  mid: {n_envs: 64, hyperparams: {n_steps: 64, batch_size: 1024, n_epochs: 10,
                                   learning_rate: 3.0e-4, policy_kwargs: {net_arch: [128, 128], log_std_init: -1.5}}}
  # today's, with the learning rate decaying linearly to 0 over the budget (the zoo's lin_):
  # a constant 3e-4 let the deterministic policy lose whole speeds between two checks
  today-lin: {n_envs: 16, hyperparams: {n_steps: 256, batch_size: 1024, n_epochs: 10,
                                        learning_rate: lin_3.0e-4, policy_kwargs: {net_arch: [256, 256], log_std_init: -1.5}}}
