# PPO recipes for CPABicycleFullRange-v1, judged by their time to solve (agents.solve's
# targets): python -m agents.seeds agents/configs/recipes/full_range.yaml --seeds 5
name: full_range
env: CPABicycleFullRange-v1
# The training variant of the task: 25 deg starts, 6 s episodes, a new heading command
# within +-60 deg every 2 s (so that the policy learns to turn as well as to hold).
train_env_kwargs: {init_roll: 0.436332, time_limit: 6.0, heading_command: random,
                   heading_interval: 2.0, heading_range: 1.047198}
timesteps: 1000000
check: {every: 100000, episodes: 20}
confirm: {episodes: 50}
recipes:
  # ppo.yaml's CPABicycleFullRange-v1 block (the -v0 recipe), for reference
  today: {n_envs: 16, hyperparams: {n_steps: 256, batch_size: 1024, n_epochs: 10}}
  # large rollouts of the batched env, fewer epochs (throughput 2.4-2.8x today's)
  wide: {n_envs: 256, hyperparams: {n_steps: 32, batch_size: 4096, n_epochs: 5}}
