# Adaptive cruise control (upper level, 6.68) behind the backup-set shield: brake at the bound, the
# leader braking at 1 m/s^2 in the rollout (the hardest braking of the shipped scenarios). Nominal dynamics.
env:
  id: safe_envs/AdaptiveCruise-v0
  kwargs: {initial_state: random}
shield: {type: backup}
agents: [uniform, bang_bang, greedy, policy]
policy: {type: acc_upper, c_v: 5.0, gamma: 1.0, p_delta: 100.0, comfort: 2.0}  # the CLF-CBF QP (6.69)-(6.72)
hold: 1.0
episodes: 10000
batch: 2500
episode_seconds: 60.0
seed: 0
