# SAC + HER on the goal-conditioned view mdc_env/ModularArmGoal-v0 (sparse reward: 0 within tolerance, else -1).
default:
  policy: MultiInputPolicy
  n_timesteps: 3.0e+5
  n_envs: 1
  n_workers: 0
  env_kwargs: {reward_type: sparse}
  eval_freq: 20000
  eval_episodes: 20
  eval_seed: 1000000
  save_freq: 50000
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs:
    n_sampled_goal: 4
    goal_selection_strategy: future
  buffer_size: 300000
  learning_starts: 5000
  batch_size: 256
  train_freq: 1
  gradient_steps: 1
  gamma: 0.95
  tau: 0.005
  learning_rate: 1.0e-3
  policy_kwargs:
    net_arch: [256, 256]

random_reach: {}
