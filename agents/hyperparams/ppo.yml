# PPO hyperparameters, keyed by environment id (the layout of rl-baselines3-zoo's ppo.yml).
# `drone-rad train` reads the entry of its --env (default DroneRad-v0); every run copies the
# entry it used into its run folder.
DroneRad-v0:
  n_timesteps: 4000000
  n_envs: 256              # sub-environments stepped as one numpy batch
  torch_threads: 2         # the machine's two cores
  policy: MlpPolicy
  policy_kwargs:
    net_arch: [128, 128]
    log_std_init: -0.5
  n_steps: 32              # 256 x 32 = 8192 transitions per update
  batch_size: 2048
  n_epochs: 5
  learning_rate: 3.0e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  normalize:               # VecNormalize, saved with the model
    norm_obs: true
    norm_reward: true
    clip_obs: 10.0
  env_kwargs:              # DroneRad-v0 keywords for training (evaluation always uses the defaults)
    attenuation: [0.0, 2.0]  # obstacles of mu 0-2 /m: the default (mu 0) and the attenuating condition both in reach
  guidance:                # the action layer (agents/guidance.py)
    max_accel: 4.0
    obstacle_margin: 0.5
    wall_margin: 0.5
    rate: 2.0
  eval:
    every_timesteps: 500000
    episodes: 64
