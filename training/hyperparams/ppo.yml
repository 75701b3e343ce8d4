# PPO with one policy shared by every module (training.bridge.ModuleVecEnv).
# Blocks: `default`, then the scenario's block on top (rl-baselines3-zoo style).
# Timesteps are module-samples: one step of a 6-module arm is 6 timesteps.
# Bridge keys: n_arms (arms in the VecEnv), n_workers (subprocesses, 0 = in-process),
# features (error: unit error direction + log distance inside the policy; none: raw observation),
# env_kwargs (mdc_env.parallel_env keyword arguments), eval_env_kwargs (overrides for evaluation).
# Everything else is a stable_baselines3.PPO argument.
default:
  policy: MlpPolicy
  n_timesteps: 2.0e+6
  n_arms: 8
  n_workers: 0
  features: error
  env_kwargs: {}
  eval_freq: 200000
  eval_episodes: 20
  eval_seed: 1000000
  save_freq: 500000
  n_steps: 128
  batch_size: 1024
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: 3.0e-4
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs:
    net_arch: {pi: [64, 64], vf: [64, 64]}
    activation_fn: tanh
    log_std_init: -0.5

random_reach: {}

random_obstacles:
  n_timesteps: 5.0e+6

paper_reach:
  n_timesteps: 1.0e+6

paper_two_bars:
  n_timesteps: 2.0e+6
