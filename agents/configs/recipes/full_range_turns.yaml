# Fine-tuning the shipped full-range policy to turn at speed: the training variant with the
# upright term's scale growing with the target above 1.2 m/s (TaskConfig upright_speed), and
# the turning target (+-45 deg, >= 95 % from 0.8 m/s) added to the checks:
#   python -m cpa_gym_agents seeds agents/configs/recipes/full_range_turns.yaml --seeds 2
name: full_range_turns
env: CPABicycleFullRange-v1
train_env_kwargs: {init_roll: 0.436332, heading_command: random, heading_interval: 5.0,
                   heading_range: 0.785398, upright_speed: 1.2}
timesteps: 1000000
check: {every: 50000, episodes: 20, turn_deg: 45}
confirm: {episodes: 50}
recipes:
  finetune: {n_envs: 16, init_from: agents/pretrained/base/full-range,
             hyperparams: {n_steps: 256, batch_size: 1024, n_epochs: 10,
                           learning_rate: lin_1.0e-4, policy_kwargs: {net_arch: [256, 256], log_std_init: -1.5}}}
