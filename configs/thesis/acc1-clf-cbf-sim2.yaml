name: acc1-clf-cbf-sim2
title: ACC application 1, CLF-CBF QP with Smith predictor, simulation 2
section: 6.4.2.3, Fig. 33
env:
  id: safe_envs/CruiseDelay-v0
  kwargs:
    scenario: sim2
    dt: 0.01
    throttle_min: -100.0
policy:
  type: clf_cbf_delay
  c_v: 5.0
  gamma: 10.0
  p_delta: 100.0
  throttle_range:
  - -100.0
  - 100.0
horizon: 100.0
quick_horizon: 60.0
evaluate_after: 0.0
thesis_outcome: held
checks:
- tracks_cruise
notes: 'The thesis solves this QP in closed form (Ames et al. 2017), without input bounds, on the linear model (6.59):
  the throttle range is lifted to [-100, 100] %, which the linear model reads as braking.'
