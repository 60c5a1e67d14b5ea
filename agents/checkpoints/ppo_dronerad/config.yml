algorithm: PPO
observation: all
n_timesteps: 360000
n_envs: 128
env_kwargs:
  reward_weights:
    progress: 0.0
mixture:
- share: 0.35
  keywords: {}
- share: 0.15
  keywords:
    attenuation:
    - 0.0
    - 2.0
- share: 0.2
  keywords:
    tier: weak
- share: 0.15
  keywords:
    tier: shielded
- share: 0.15
  keywords:
    tier: cluttered
torch_threads: 1
policy: MlpPolicy
policy_kwargs:
  net_arch:
  - 128
  - 128
  log_std_init: -1.0
n_steps: 16
batch_size: 512
n_epochs: 10
learning_rate: 0.0003
gamma: 0.97
gae_lambda: 0.95
clip_range: 0.2
ent_coef: 0.0
vf_coef: 0.5
max_grad_norm: 0.5
normalize:
  norm_obs: true
  norm_reward: true
  clip_obs: 10.0
guidance:
  layer: goal
  goal_expert: info
  goal_reach: 4.0
eval:
  every_timesteps: 90112
  episodes: 64
env_id: DroneRad-v7
seed: 0
observed_obstacles: 4
trained_timesteps: 360448
wall_time_s: 1182.0
steps_per_s: 304.9
versions:
  drone-rad: 0.3.0.dev0
  gymnasium: 1.2.2
  numba: 0.68.1
  numpy: 2.4.6
  stable-baselines3: 2.9.2
  torch: 2.13.0+cpu
final_success_rate: 1.0
eval_success_rate:
- 1.0
- 1.0
- 1.0
- 1.0
eval_timesteps:
- 90112
- 180224
- 270336
- 360448
