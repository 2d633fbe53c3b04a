# Residual RecurrentPPO (sb3-contrib; python -m benchmarks.train_rl --algo recurrent-ppo --residual ID):
# ppo_residual.yml's settings with an LSTM (32 units, one layer, actor and critic each their own) in
# front of a [64] head; 4 epochs of 1024-sample minibatches instead of 10 of 512, 150k steps (an LSTM
# epoch over the rollout costs several MLP ones: RecurrentPPO trains several times slower than PPO).
PneumaticPosition-v0: &linear
  n_envs: 16
  n_timesteps: !!float 1.5e5
  policy: 'MlpLstmPolicy'
  env_kwargs: "{'effort_weight': 0.0}"
  normalize: "{'norm_obs': True, 'norm_reward': True}"
  env_wrapper:
    - gymnasium.wrappers.TimeLimit:
        max_episode_steps: 1000
  n_steps: 256
  batch_size: 1024
  n_epochs: 4
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(net_arch=[64], lstm_hidden_size=32, n_lstm_layers=1, log_std_init=-2.0)"

PneumaticPositionNonlinear-v0:
  <<: *linear
