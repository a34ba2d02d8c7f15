# The pedal vehicle (AdaptiveCruisePedals-v0) behind the backup-set shield, which acts on the pedals: no
# throttle and full brake, the leader braking at 1 m/s^2 in the rollout (the hardest braking of the shipped
# scenarios). The shield is given the pedal model at the nominal parameters and the full state (the pedal
# lags included; our choice, the thesis's model-free lower level does not know them). Nominal dynamics.
env:
  id: safe_envs/AdaptiveCruisePedals-v0
  kwargs: {initial_state: random}
shield: {type: backup}
agents: [uniform, bang_bang, greedy, policy]
policy:  # the thesis's upper level (6.69)-(6.72) and model-free lower level (6.4.3.3), as acc2-upper-lower
  type: acc_upper_lower
  c_v: 5.0
  gamma: 1.0
  p_delta: 100.0
  comfort: 2.0
  lower: {alpha_th: 0.05, alpha_br: -0.25, kp_th: 2.0, kp_br: 2.0, window: 20}
hold: 1.0
episodes: 10000
batch: 2500
episode_seconds: 60.0
seed: 0
