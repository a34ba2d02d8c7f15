# The reaction wheel pendulum with the thesis's ECBF (6.15), K_b = [2000, 100], on the linearized
# model (6.10) as in section 6.1.2; random initial states in the box of initial_state: random
# (|alpha| <= 0.06 rad, inside |alpha| <= 0.087), random agents, nominal dynamics.
env:
  id: safe_envs/ReactionWheelPendulum-v0
  kwargs: {initial_state: random}
shield: {type: ecbf, barriers: ecbf, gains: [2000, 100], model: linear}
agents: [uniform, bang_bang, policy]
policy: {type: lqr, K: [-3.906, -0.599, -0.0569], reference_states: [0]}  # (6.12), the thesis's law
hold: 0.02
episodes: 10000
batch: 2500
episode_seconds: 1.0
seed: 0
