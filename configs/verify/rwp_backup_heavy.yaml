# As rwp_backup.yaml with the pendulum mass +30 % (the env's "perturbed" dynamics) and the shield in its
# robust form: the backup rollout checked with the nominal and the heavier pendulum.
env:
  id: safe_envs/ReactionWheelPendulum-v0
  kwargs: {initial_state: random}
shield: {type: backup, robust: {pendulum_mass: [1.0, 1.3]}}
agents: [uniform, bang_bang, greedy]
hold: 0.02
mismatch: {pendulum_mass: [1.3, 1.3]}
episodes: 10000
batch: 2500
episode_seconds: 1.0
seed: 0
