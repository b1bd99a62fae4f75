# A hyperparameter grid: 3 learning rates x 2 clip ranges x 3 seeds on the default task,
# 200k steps a run (the grid keys override agents/configs/ppo.yaml's block, like
# train.py --hyperparams).
#   python -m cpa_gym_agents sweep agents/configs/sweeps/ppo_lr.yaml
name: ppo-lr
algo: ppo
tasks: [CPABicycle-v0]
seeds: [0, 1, 2]
timesteps: 200000
eval_episodes: 200
grid:
  learning_rate: [1.0e-4, 3.0e-4, 1.0e-3]
  clip_range: [0.1, 0.2]
cpus_per_trial: 1
