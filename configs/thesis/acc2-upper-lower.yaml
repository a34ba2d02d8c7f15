name: acc2-upper-lower
title: ACC application 2, upper level + model-free lower level on the pedal vehicle
section: 6.4.3.4, Figs. 42-43
env:
  id: safe_envs/AdaptiveCruisePedals-v0
  kwargs: {}
policy:
  type: acc_upper_lower
  c_v: 5.0
  gamma: 1.0
  p_delta: 100.0
  comfort: 2.0
  lower:
    alpha_th: 0.05
    alpha_br: -0.25
    kp_th: 2.0
    kp_br: 2.0
    window: 20
horizon: 60.0
quick_horizon: 60.0
evaluate_after: 0.0
thesis_outcome: held
checks:
- comfort
finding: >-
  Not reproduced with our pedal vehicle. The upper level alone rides the barrier (worst h = 1.4e-7 m in
  acc2-upper): with gamma = 1 and the comfort bound of -2 m/s^2 it leaves no margin, and the lower level's
  0.5 s output filters (6.4.3.3) and the pedal lags delay the braking, so the headway is lost by about 6 m
  while the leader brakes. The thesis's lower level ran on a MathWorks vehicle model that cannot be used here.
finding_outcome: violated
