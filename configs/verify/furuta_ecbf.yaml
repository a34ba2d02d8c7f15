# The Furuta pendulum with the thesis's ECBF, K_b = [1100, 50], on the linearized model (6.37),
# explicit solution (section 6.2.2); nominal dynamics.
env:
  id: safe_envs/FurutaPendulum-v0
  kwargs: {initial_state: random}
shield: {type: ecbf, gains: [1100, 50], model: linear}
agents: [uniform, bang_bang, policy]
policy: {type: lqr, K: [-0.1812, -8.8716, -0.2146, -0.9226], reference_states: [0, 1]}  # (6.39)
hold: 0.02
episodes: 10000
batch: 2500
episode_seconds: 1.0
seed: 0
