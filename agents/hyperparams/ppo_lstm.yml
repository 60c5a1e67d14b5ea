# The belief-free learned baseline: sb3-contrib's RecurrentPPO on the observation without the
# belief's output (the drone's state, the obstacles, the latest readings, time), so that its LSTM
# has to learn its own belief from the readings, as RAD-A2C does; the same task, mixture, action
# layer and wall-clock budget (15 min on 2 cores) as ppo.yml's agent. Not the shipped checkpoint:
#   drone-rad train --config agents/hyperparams/ppo_lstm.yml --output runs/ppo_lstm
DroneRad-v7:
  algorithm: RecurrentPPO
  observation: belief_free
  n_timesteps: 1500000     # what 15 minutes train here (about a third of the PPO agent's steps)
  n_envs: 128
  mixture:
    - {share: 0.35, keywords: {}}
    - {share: 0.15, keywords: {attenuation: [0.0, 2.0]}}
    - {share: 0.2, keywords: {tier: weak}}
    - {share: 0.15, keywords: {tier: shielded}}
    - {share: 0.15, keywords: {tier: cluttered}}
  torch_threads: 1
  policy: MlpLstmPolicy
  policy_kwargs:
    net_arch: [128]
    lstm_hidden_size: 128
    log_std_init: -0.5
  n_steps: 64              # 128 x 64 = 8192 transitions per update, sequences of 64 steps
  batch_size: 2048
  n_epochs: 5
  learning_rate: 3.0e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  normalize:
    norm_obs: true
    norm_reward: true
    clip_obs: 10.0
  guidance:                # no residual: its chase reads the belief, which this baseline must not see
    residual: false
    max_accel: 5.0
    obstacle_margin: 0.5
    wall_margin: 0.5
    rate: 2.0
    braking: 3.0
  eval:
    every_timesteps: 500000
    episodes: 64
