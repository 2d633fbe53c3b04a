# RL-goal lever (goal2): ppo_stack4_big_lin.yml with 8 stacked frames instead of 4 (1M steps).
PneumaticPosition-v0: &linear
  n_envs: 16
  n_timesteps: !!float 1e6
  frame_stack: 8
  policy: 'MlpPolicy'
  normalize: "{'norm_obs': True, 'norm_reward': True}"
  env_wrapper:
    - gymnasium.wrappers.TimeLimit:
        max_episode_steps: 1000
  n_steps: 256
  batch_size: 512
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: lin_3e-4
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(net_arch=[256, 256], log_std_init=-1.0)"

PneumaticPositionNonlinear-v0:
  <<: *linear
