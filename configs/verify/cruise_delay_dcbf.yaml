# Adaptive cruise control with the throttle delay (section 6.4.2), the DCBF (6.73) with
# gamma_d = 0.1 on the measured state (scenario sim1).
env:
  id: safe_envs/CruiseDelay-v0
  kwargs: {initial_state: random}
shield: {type: dcbf, gamma_d: 0.1, solver: explicit}
agents: [uniform, bang_bang]
hold: 2.0
episodes: 10000
batch: 2500
episode_seconds: 100.0
seed: 0
