# As furuta_backup.yaml, but each episode's arm is heavier than the shield's model (arm mass m_0 x
# U(1.3, 1.6514); 1.6514: the thesis's "real dynamics"), and the shield in its robust form: the backup
# rollout checked at both ends of the arm-mass range.
env:
  id: safe_envs/FurutaPendulum-v0
  kwargs: {initial_state: random}
shield: {type: backup, robust: {arm_mass: [1.3, 1.6514]}}
agents: [uniform, bang_bang, greedy]
hold: 0.02
mismatch: {arm_mass: [1.3, 1.6514]}
episodes: 10000
batch: 2500
episode_seconds: 1.0
seed: 0
