# Residual PPO observing the spring constant of the load (a reference that knows the load):
# ppo_residual.yml with env_kwargs observe_spring (the observation gets the spring constant, N/m).
PneumaticPosition-v0: &linear
  n_envs: 16
  n_timesteps: !!float 3e5
  policy: 'MlpPolicy'
  env_kwargs: "{'observe_spring': True, 'effort_weight': 0.0}"
  normalize: "{'norm_obs': True, 'norm_reward': True}"
  env_wrapper:
    - gymnasium.wrappers.TimeLimit:
        max_episode_steps: 1000
  n_steps: 256
  batch_size: 512
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-2.0)"

PneumaticPositionNonlinear-v0:
  <<: *linear
