# PPO on the centralized Gymnasium view mdc_env/ModularArm-v0: one policy sees state() and drives all 2N joints.
# n_envs copies of the env; n_workers > 0 puts each copy in its own subprocess (SubprocVecEnv).
# Timesteps are arm steps.
default:
  policy: MlpPolicy
  n_timesteps: 1.0e+6
  n_envs: 8
  n_workers: 0
  env_kwargs: {}
  eval_freq: 50000
  eval_episodes: 20
  eval_seed: 1000000
  save_freq: 100000
  n_steps: 256
  batch_size: 256
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: 3.0e-4
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs:
    net_arch: {pi: [128, 128], vf: [128, 128]}
    activation_fn: tanh
    log_std_init: -0.5

random_reach: {}
