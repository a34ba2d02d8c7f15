# The car with the 0.5 s throttle delay (section 6.4.2) behind the backup-set shield: the rollout first
# plays the commands already sent, then the candidate, then zero throttle (the car has no brake), the
# leader braking at 1 m/s^2. Nominal dynamics.
env:
  id: safe_envs/CruiseDelay-v0
  kwargs: {initial_state: random}
shield: {type: backup}
agents: [uniform, bang_bang, greedy, policy]
policy: {type: smith_pi, kp: 10.0, ki: 5.0}  # (6.66) with the Smith predictor
hold: 2.0
episodes: 10000
batch: 2500
episode_seconds: 100.0
seed: 0
