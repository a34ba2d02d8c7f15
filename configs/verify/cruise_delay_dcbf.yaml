# Adaptive cruise control with the throttle delay (section 6.4.2), the DCBF (6.73) with
# gamma_d = 0.1 on the Smith-predicted state, as in section 6.4.2.3 (scenario sim1).
env:
  id: safe_envs/CruiseDelay-v0
  kwargs: {initial_state: random}
# A 1 m margin (ours): the shield keeps its model's next sample safe, and its model (the Smith-predicted
# state) is not the plant, which then crossed the headway limit by up to 0.5 m with no infeasible step
# reported; with the margin, 0 violations in 10 000 episodes (docs/verify.md).
shield: {type: dcbf, gamma_d: 0.1, state: smith, margin: 1.0}  # margin in m
agents: [uniform, bang_bang, policy]
policy: {type: smith_pi, kp: 10.0, ki: 5.0}  # (6.66) with the Smith predictor
hold: 2.0
episodes: 10000
batch: 2500
episode_seconds: 100.0
seed: 0
