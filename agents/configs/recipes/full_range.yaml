# PPO recipes for CPABicycleFullRange-v1, judged by their time to solve (agents.solve's
# targets): python -m cpa_gym_agents seeds agents/configs/recipes/full_range.yaml --seeds 5
name: full_range
env: CPABicycleFullRange-v1
# The training variant of the task (agents.tasks.TRAINING_ENV_KWARGS): 25 deg starts and a
# new heading command within +-45 deg at 5 s (the first half holds the heading at reset, the
# second half turns: a policy learns both).
train_env_kwargs: {init_roll: 0.436332, heading_command: random, heading_interval: 5.0,
                   heading_range: 0.785398}
timesteps: 1000000
check: {every: 100000, episodes: 20}
confirm: {episodes: 50}
# Every recipe names its learning rate and network: the rest comes from ppo.yaml's block of
# the task (gamma 0.99, GAE 0.95, clip 0.2, ...), which may change.
recipes:
  # ppo.yaml's CPABicycleFullRange-v0 block (the -v0 recipe: a constant 3e-4), for reference
  today: {n_envs: 16, hyperparams: {n_steps: 256, batch_size: 1024, n_epochs: 10,
                                    learning_rate: 3.0e-4, policy_kwargs: {net_arch: [256, 256], log_std_init: -1.5}}}
  # large rollouts of the batched env, fewer epochs (throughput 2.4-2.8x today's)
  wide: {n_envs: 256, hyperparams: {n_steps: 32, batch_size: 4096, n_epochs: 5,
                                    learning_rate: 3.0e-4, policy_kwargs: {net_arch: [256, 256], log_std_init: -1.5}}}
  # today's rollout and gradient steps per sample, collected by 4x the envs, on a network
  # of half the width (a quarter of the update's multiply-adds)
  mid: {n_envs: 64, hyperparams: {n_steps: 64, batch_size: 1024, n_epochs: 10,
                                   learning_rate: 3.0e-4, policy_kwargs: {net_arch: [128, 128], log_std_init: -1.5}}}
  # trial 9 of the Optuna search (python -m cpa_gym_agents search agents/configs/recipes/full_range.yaml
  # --trials 16 --seed 28 ...; docs/agents.md): 64 envs x 16 steps, 8 minibatches of 128,
  # 3 epochs, a constant learning rate of 2e-3, 64 x 64
  fast: {n_envs: 64, hyperparams: {n_steps: 16, batch_size: 128, n_epochs: 3,
                                   learning_rate: 0.0019763586596845068,
                                   policy_kwargs: {net_arch: [64, 64], log_std_init: -1.5}}}
  # fast with the learning rate decaying linearly from 2e-3 to 0 over the budget: its two
  # unsolved seeds fell at whole speeds between checks at a constant rate
  fast-lin: {n_envs: 64, hyperparams: {n_steps: 16, batch_size: 128, n_epochs: 3,
                                       learning_rate: lin_2.0e-3,
                                       policy_kwargs: {net_arch: [64, 64], log_std_init: -1.5}}}
  # fast-lin with minibatches of 256 (half as many gradient steps per rollout): on the Intel
  # Xeon a gradient step of the 64 x 64 network costs about the same for 128 or 256 samples
  # (the optimiser's and autograd's overhead): 2.95-3.36x the previous recipe's env-steps/s
  # there, fast-lin 1.69-2.62x in the same three runs of benchmarks/bench_train.py. Seeds 0
  # and 1 did not solve in 1M steps (20 and 50 % from +-20 deg at 0.56 m/s, 65 and 80 % at
  # 0.8 m/s, where the LQR has 35 and 85 %), so it cannot meet 4 of 5; the other seeds were
  # not run (docs/agents.md)
  fast-lin-b256: {n_envs: 64, hyperparams: {n_steps: 16, batch_size: 256, n_epochs: 3,
                                            learning_rate: lin_2.0e-3,
                                            policy_kwargs: {net_arch: [64, 64], log_std_init: -1.5}}}
  # fast-lin with the left-right symmetric policy (cpa_gym_agents.policies.mirror), which the robust recipe
  # needed at the lowest speeds: a plain network can hold a standing steer torque off by a
  # standing heading error, and on AMD EPYCs seed 0 of fast-lin never passed the +-3 deg
  # cells at 0.56 and 0.8 m/s. Each update runs the network twice per sample.
  fast-lin-mirror: {n_envs: 64, hyperparams: {policy: MirrorMlpPolicy, n_steps: 16, batch_size: 128,
                                              n_epochs: 3, learning_rate: lin_2.0e-3,
                                              policy_kwargs: {net_arch: [64, 64], log_std_init: -1.5}}}
