# RL-goal lever: budget + the chamber pressures observed. ppo.yml with 2M steps and observe_pressures.
PneumaticPosition-v0: &linear
  n_envs: 16
  n_timesteps: !!float 2e6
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
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-1.0)"
  env_kwargs: "{'observe_pressures': True}"

PneumaticPositionNonlinear-v0:
  <<: *linear
