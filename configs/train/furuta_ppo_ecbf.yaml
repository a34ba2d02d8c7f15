# PPO on the Furuta pendulum with the ECBF shield, K_b = [1100, 50] (6.40), on the linear pair of
# barriers theta1_max -/+ theta1 >= 0 (no L_g L_f h = 0 point): agent at 100 Hz, shield at 1 kHz.
algo: ppo
env:
  id: safe_envs/FurutaPendulum-v0
  kwargs: {initial_state: random}
shield: {type: ecbf, barriers: linear_pair, gains: [1100, 50]}
action_repeat: 10
max_episode_seconds: 4.0
n_envs: 4
n_timesteps: 200000
seed: 0
eval_freq: 50000
policy: MlpPolicy
policy_kwargs: {net_arch: [64, 64]}
hyperparams: {n_steps: 512, batch_size: 256, learning_rate: 3.0e-4, gamma: 0.99, gae_lambda: 0.95, n_epochs: 10}
baseline:
  policy: {type: lqr, K: [-0.1812, -8.8716, -0.2146, -0.9226], reference_states: [0, 1]}
