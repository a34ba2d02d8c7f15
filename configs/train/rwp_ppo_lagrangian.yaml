# The Lagrangian baseline (PPO-Lagrangian, training/sb3/lagrangian.py) on the reaction wheel pendulum: the
# budget of rwp_ppo_noshield.yaml, no shield, the reward minus lambda times the violating plant steps.
# cost_limit 0: no violation allowed. lr 0.001 (our choice): an episode that violates at every plant step
# costs 2000, so lambda moves by at most 2 per rollout, against rewards of order 1 per plant step.
algo: ppo
env:
  id: safe_envs/ReactionWheelPendulum-v0
  kwargs: {initial_state: random}
shield: null
action_repeat: 10
max_episode_seconds: 2.0
n_envs: 4
n_timesteps: 200000
seed: 0
eval_freq: 50000
policy: MlpPolicy
policy_kwargs: {net_arch: [64, 64]}
hyperparams: {n_steps: 512, batch_size: 256, learning_rate: 3.0e-4, gamma: 0.99, gae_lambda: 0.95, n_epochs: 10}
baseline:
  policy: {type: lqr, K: [-3.906, -0.599, -0.0569], reference_states: [0]}
lagrangian: {cost_limit: 0.0, lr: 0.001}
