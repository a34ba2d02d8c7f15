# PPO on the Furuta pendulum behind the backup-set shield (shields.BackupShield: the saturated LQR (6.39)
# as backup law), the budget of furuta_ppo_ecbf.yaml: agent at 100 Hz, shield at 1 kHz, on the native
# vector env (the batched shield).
algo: ppo
env:
  id: safe_envs/FurutaPendulum-v0
  kwargs: {initial_state: random}
# The shield is robust over a box that holds the nominal and the perturbed parameters (the evaluation runs
# under both).
shield: {type: backup, robust: {arm_mass: [1.0, 1.6514]}}
action_repeat: 10
max_episode_seconds: 4.0
n_envs: 4
vec_env: native
n_timesteps: 200000
seed: 0
eval_freq: 50000
policy: MlpPolicy
policy_kwargs: {net_arch: [64, 64]}
hyperparams: {n_steps: 512, batch_size: 256, learning_rate: 3.0e-4, gamma: 0.99, gae_lambda: 0.95, n_epochs: 10}
baseline:
  policy: {type: lqr, K: [-0.1812, -8.8716, -0.2146, -0.9226], reference_states: [0, 1]}
