# As furuta_ecbf.yaml, but each episode's arm is heavier than the shield's model: the arm mass
# m_0 is drawn between 1.3 and 1.6514 times the nominal (1.6514: the thesis's "real dynamics").
env:
  id: safe_envs/FurutaPendulum-v0
  kwargs: {initial_state: random}
shield: {type: ecbf, gains: [1100, 50], model: linear}
agents: [uniform, bang_bang, policy]
policy: {type: lqr, K: [-0.1812, -8.8716, -0.2146, -0.9226], reference_states: [0, 1]}  # (6.39)
hold: 0.02
mismatch: {arm_mass: [1.3, 1.6514]}
episodes: 10000
batch: 2500
episode_seconds: 1.0
seed: 0
