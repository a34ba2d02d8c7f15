# PPO on the MIMO maglev plate behind the thesis's shield, ECBF (6.49) per plate position, the gains of configs/verify/maglev_ecbf.yaml; otherwise
# as maglev_ppo_noshield.yaml.
algo: ppo
env:
  id: safe_envs/Maglev-v0
  kwargs: {initial_state: random}
shield: {type: ecbf, gains: [[2000, 200], [2000, 200], [2000, 500]]}  # the exact QP (the default solver)
action_repeat: 10
max_episode_seconds: 1.0
n_envs: 4
n_timesteps: 200000
seed: 0
eval_freq: 50000
policy: MlpPolicy
policy_kwargs: {net_arch: [64, 64]}
hyperparams: {n_steps: 512, batch_size: 256, learning_rate: 3.0e-4, gamma: 0.99, gae_lambda: 0.95, n_epochs: 10}
baseline:
  policy: {type: maglev_smc, lam: [50, 50, 50], eta: [30, 30, 30], phi: [0.05, 0.05, 0.05], beta: 1.5}
