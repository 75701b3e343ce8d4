# SAC on the centralized Gymnasium view mdc_env/ModularArm-v0 (state() in, all 2N joint rates out).
default:
  policy: MlpPolicy
  n_timesteps: 3.0e+5
  n_envs: 1
  n_workers: 0
  env_kwargs: {}
  eval_freq: 20000
  eval_episodes: 20
  eval_seed: 1000000
  save_freq: 50000
  buffer_size: 300000
  learning_starts: 5000
  batch_size: 256
  train_freq: 1
  gradient_steps: 1
  gamma: 0.98
  tau: 0.005
  learning_rate: 3.0e-4
  policy_kwargs:
    net_arch: [256, 256]

random_reach: {}
