# Residual pilot: ppo_residual.yml with generalized state-dependent exploration (gSDE, Raffin et al. 2021):
# the exploration noise is a function of the state, resampled every 8 samples, instead of white noise
# at 200 Hz that the plant filters out before it changes the reward.
PneumaticPosition-v0: &linear
  n_envs: 16
  n_timesteps: !!float 3e5
  policy: 'MlpPolicy'
  use_sde: True
  sde_sample_freq: 8
  env_kwargs: "{'effort_weight': 0.0}"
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
