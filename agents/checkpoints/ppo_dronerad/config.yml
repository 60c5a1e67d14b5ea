n_timesteps: 4000000
n_envs: 256
torch_threads: 2
policy: MlpPolicy
policy_kwargs:
  net_arch:
  - 128
  - 128
  log_std_init: -0.5
n_steps: 32
batch_size: 2048
n_epochs: 5
learning_rate: 0.0003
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
env_kwargs:
  attenuation:
  - 0.0
  - 2.0
guidance:
  max_accel: 4.0
  obstacle_margin: 0.5
  wall_margin: 0.5
  rate: 2.0
eval:
  every_timesteps: 500000
  episodes: 64
env_id: DroneRad-v0
seed: 0
trained_timesteps: 4005888
wall_time_s: 780.7
steps_per_s: 5131.3
eval_success_rate:
- 1.0
- 0.984
- 0.984
- 1.0
- 0.984
- 0.984
- 1.0
- 1.0
