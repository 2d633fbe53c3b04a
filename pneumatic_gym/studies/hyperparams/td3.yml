# TD3 on PneumaticPosition-v0, rl-zoo3 format (top-level key: the env id), plus one key of ours:
# action_repeat (not an rl-zoo3 key; benchmarks.train_rl applies it in the VecEnv adapter and the loaded
# agent holds its action for that many samples itself, so it runs on the default 200 Hz env).
# Why action_repeat 4 (decisions at 50 Hz): at 200 Hz one action changes the return very little (the
# action gap shrinks with dt), and SAC/TD3 without it plateaued at eval IAE ~0.24 m s (3-4x worse than
# PPO) in 200k steps, with or without frame stacking; with it they learn in ~20k decisions (docs/rl.md).
# gamma 0.95 per decision is a 20-decision (0.4 s) horizon, as 0.98 per 5 ms sample was for PPO.
# 4 envs, two gradient steps per vector step of 4 transitions (replay ratio 0.5); net_arch [64, 64].
# n_timesteps counts decisions (SB3 steps): 200k decisions = 800k env samples.
PneumaticPosition-v0: &linear
  n_envs: 4
  n_timesteps: !!float 2e5
  policy: 'MlpPolicy'
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  env_wrapper:
    - gymnasium.wrappers.TimeLimit:
        max_episode_steps: 1000
  learning_rate: !!float 3e-4
  buffer_size: 200000
  learning_starts: 2000
  batch_size: 256
  tau: 0.01
  gamma: 0.95
  train_freq: 1
  gradient_steps: 2
  noise_type: 'normal'
  noise_std: 0.1
  action_repeat: 4
  policy_kwargs: "dict(net_arch=[64, 64])"

# The nonlinear plant (python -m benchmarks.train_rl --plant nonlinear): the linear entry's settings
# (a YAML merge key), the starting point of the nonlinear-trained agents (docs/rl.md).
PneumaticPositionNonlinear-v0:
  <<: *linear
