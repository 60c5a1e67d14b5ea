# Agent hyperparameters, keyed by environment id (the layout of rl-baselines3-zoo's ppo.yml).
# `drone-rad train` reads the entry of its --env (default DroneRad-v7); every run copies the
# entry it used, with what ran, into its run folder's config.yml.
DroneRad-v7:
  algorithm: PPO
  observation: all         # every feature, the belief's among them
  n_timesteps: 360000      # decisions: one per measurement interval (10 control steps), 3.6M control steps; Info's
                           # choice at every decision makes one cost 2.1-2.4 ms (the iLQR's goal 1.4 ms): 400k took
                           # 848-944 s alone, 600k would take 21 min
  n_envs: 128              # sub-environments, stepped as compiled batches (one per mixture group)
  env_kwargs:              # every group's keywords: the reward is the time to capture alone (held-out default
                           # scenes: 2.09x the oracle; with the progress term 2.12x)
    reward_weights: {progress: 0.0}
  mixture:                 # the training scenes: shares of the sub-environments, DroneRad-v7 keywords
    - {share: 0.35, keywords: {}}                        # default: 0-4 obstacles, 5e3-5e4 cps m^2
    - {share: 0.15, keywords: {attenuation: [0.0, 2.0]}} # obstacles of mu 0-2 /m
    - {share: 0.2, keywords: {tier: weak}}
    - {share: 0.15, keywords: {tier: shielded}}
    - {share: 0.15, keywords: {tier: cluttered}}
  torch_threads: 1         # measured, 300k steps: idle 15.4k steps/s (2 threads 18.8k); two busy loops beside it 2.9k (3.1k);
                           # beside a test run 4.7k (3.0k): one thread loses a fifth idle and wins up to 1.6x under contention
  policy: MlpPolicy
  policy_kwargs:
    net_arch: [128, 128]
    log_std_init: -1.0     # a goal moved by about 1.5 m at first
  n_steps: 16              # 128 x 16 = 2048 decisions per update
  batch_size: 512
  n_epochs: 10
  learning_rate: 3.0e-4
  gamma: 0.97              # per decision, a second
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  normalize:               # VecNormalize; its observation statistics are saved as normalizer.npz
    norm_obs: true
    norm_reward: true
    clip_obs: 10.0
  guidance:                # the action layer (agents/guidance.py)
    layer: goal            # the policy moves an expert's goal at each reading; the expert flies it
    goal_expert: info      # the InfoExpert's: a zero command is Info itself
    goal_reach: 4.0        # a full command moves the goal 4 m on each axis, never more than the credible radius
  eval:
    every_timesteps: 100000
    episodes: 64
