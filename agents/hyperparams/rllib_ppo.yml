# RLlib PPO hyperparameters, keyed by environment id (`drone-rad train --engine rllib`).
# The same task and action layer as ppo.yml's agent, on the default condition only (each env
# runner steps one batched env; a mixture would need one vector env per condition and runner).
DroneRad-v7:
  algorithm: RLlibPPO
  observation: all
  n_timesteps: 1000000
  env_runners: 2           # one CPU each; 0 samples in the training process
  envs_per_runner: 64      # sub-environments per runner, stepped as one compiled batch
  rollout_fragment_length: 32   # 2 x 64 x 32 = 4096 transitions per update
  env_kwargs: {}
  torch_threads: 1
  policy_kwargs:
    net_arch: [128, 128]
  minibatch_size: 1024
  n_epochs: 5
  learning_rate: 3.0e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  guidance:                # the acceleration layer (a command every control step, as RLlib's env runners step)
    residual: true
    max_accel: 5.0
    obstacle_margin: 0.5
    wall_margin: 0.5
    rate: 2.0
    braking: 3.0
