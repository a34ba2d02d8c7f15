# The reaction wheel pendulum behind the backup-set shield (shields.BackupShield): the saturated LQR
# (6.12) as backup law, its Lyapunov level set as backup set; agents that push included (greedy: the
# vertex of the action box that lowers the barrier fastest). Nominal dynamics.
env:
  id: safe_envs/ReactionWheelPendulum-v0
  kwargs: {initial_state: random}
shield: {type: backup}
agents: [uniform, bang_bang, greedy, policy]
policy: {type: lqr, K: [-3.906, -0.599, -0.0569], reference_states: [0]}  # (6.12), the thesis's law
hold: 0.02
episodes: 10000
batch: 2500
episode_seconds: 1.0
seed: 0
