# Adaptive cruise control (upper level, scenario app2: the leader brakes from 22 to 12 m/s at
# 30 s) with the CBF on the headway barrier (6.70), gamma = 1 1/s as in (6.72); random initial
# speeds and gaps with a positive headway margin.
env:
  id: safe_envs/AdaptiveCruise-v0
  kwargs: {initial_state: random}
# A 1 cm margin (ours): the shield's model does not know the leader's speed, so when the leader brakes
# its prediction of the next sample can hold while the plant crosses the limit by a fraction of a
# millimetre; the margin keeps that crossing inside the certified set (docs/verify.md).
shield: {type: cbf, gamma: 1.0, margin: 0.01}  # margin in m
agents: [uniform, bang_bang, policy]
policy: {type: acc_upper, c_v: 5.0, gamma: 1.0, p_delta: 100.0, comfort: 2.0}  # the CLF-CBF QP (6.69)-(6.72)
hold: 1.0
episodes: 10000
batch: 2500
episode_seconds: 60.0
seed: 0
