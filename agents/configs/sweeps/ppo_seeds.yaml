# The results table of the README: PPO with its configured hyperparameters
# (agents/configs/ppo.yaml) on both tasks, 4 seeds each, 200 final-evaluation episodes.
#   python -m cpa_gym_agents sweep agents/configs/sweeps/ppo_seeds.yaml        # -> runs/sweeps/ppo-seeds
name: ppo-seeds
algo: ppo
tasks: [CPABicycle-v0, CPABicycleFullRange-v0]
seeds: [0, 1, 2, 3]
eval_episodes: 200
cpus_per_trial: 1
