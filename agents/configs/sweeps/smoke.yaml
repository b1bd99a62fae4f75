# A 2-trial sweep small enough for a test (tests/test_scaleout_ray.py runs exactly this):
#   python -m cpa_gym_agents sweep agents/configs/sweeps/smoke.yaml --out runs/sweeps/smoke
name: smoke
algo: ppo
tasks: [CPABicycle-v0]
seeds: [0, 1]
timesteps: 2048
eval_episodes: 10
hyperparams: {n_envs: 4, n_steps: 256, batch_size: 256, n_epochs: 2}
grid: {}
train_args: [--checkpoint-every, "1024"]
cpus_per_trial: 1
