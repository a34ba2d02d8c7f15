name: acc1-pi-dcbf-sim2
title: ACC application 1, PI (6.66) + DCBF with Smith predictor, T = 0.5 s, simulation 2
section: 6.4.2.4, Fig. 36
env:
  id: safe_envs/CruiseDelay-v0
  kwargs:
    scenario: sim2
policy:
  type: smith_pi
  kp: 10.0
  ki: 5.0
shield:
  solver: active_set  # (the exact QP these figures were made with; the default now picks by the input)
  type: dcbf
  gamma_d: 0.1
  state: smith
horizon: 100.0
quick_horizon: 60.0
evaluate_after: 0.0
thesis_outcome: held
checks:
- tracks_cruise
