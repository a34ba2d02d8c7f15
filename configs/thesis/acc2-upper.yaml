name: acc2-upper
title: 'ACC application 2, upper level: CLF-CBF QP (6.72) with comfort bounds'
section: 6.4.3.2, Fig. 40
env:
  id: safe_envs/AdaptiveCruise-v0
  kwargs: {}
policy:
  type: acc_upper
  c_v: 5.0
  gamma: 1.0
  p_delta: 100.0
  comfort: 2.0
horizon: 60.0
quick_horizon: 60.0
evaluate_after: 0.0
thesis_outcome: held
checks:
- comfort
