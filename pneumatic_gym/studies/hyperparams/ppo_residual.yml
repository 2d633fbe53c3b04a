# Residual PPO (python -m benchmarks.train_rl --algo ppo --residual ID --residual-scale S): the entry of
# ppo.yml with a smaller initial exploration scale. The policy's output starts near zero, so the first
# episodes are the base's: SB3's orthogonal initialisation gives the action head a gain of 0.01 (initial
# mean corrections of order 0.01 S) and log_std_init -2 an exploration std of exp(-2) = 0.14 times S
# (ppo.yml's -1 gives 0.37: a plain agent must explore the whole action range, a residual one only
# around the base). The reward is the per-step absolute error only (effort_weight 0: the episode's
# reward is then minus its IAE over error_scale dt, the benchmark's score; ppo.yml's effort term,
# 0.01 a^2 on the applied action, is about a fifth of a typical step's reward where the tuned
# fuzzy-pd saturates, and trades IAE for effort).
PneumaticPosition-v0: &linear
  n_envs: 16
  n_timesteps: !!float 3e5
  policy: 'MlpPolicy'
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
