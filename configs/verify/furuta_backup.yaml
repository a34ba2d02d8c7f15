# The Furuta pendulum behind the backup-set shield: the saturated LQR (6.39) without its arm-angle term
# (the arm angle is cyclic and left free) as backup law; agents that push included. Nominal dynamics.
env:
  id: safe_envs/FurutaPendulum-v0
  kwargs: {initial_state: random}
shield: {type: backup}
agents: [uniform, bang_bang, greedy, policy]
policy: {type: lqr, K: [-0.1812, -8.8716, -0.2146, -0.9226], reference_states: [0, 1]}  # (6.39)
hold: 0.02
episodes: 10000
batch: 2500
episode_seconds: 1.0
seed: 0
