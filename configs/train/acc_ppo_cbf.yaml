# PPO on adaptive cruise control (upper level, scenario app2) behind the thesis's shield, the CBF (6.70) with gamma = 1; otherwise
# as acc_ppo_noshield.yaml.
algo: ppo
env:
  id: safe_envs/AdaptiveCruise-v0
  kwargs: {initial_state: random}
shield: {type: cbf, gamma: 1.0}
action_repeat: 10
max_episode_seconds: 60.0
n_envs: 4
n_timesteps: 200000
seed: 0
eval_freq: 50000
policy: MlpPolicy
policy_kwargs: {net_arch: [64, 64]}
hyperparams: {n_steps: 512, batch_size: 256, learning_rate: 3.0e-4, gamma: 0.99, gae_lambda: 0.95, n_epochs: 10}
baseline:
  policy: {type: acc_upper, c_v: 5.0, gamma: 1.0, p_delta: 100.0, comfort: 2.0}
