name: furuta-lqr-real
title: Furuta pendulum, LQR (6.39), real dynamics
section: 6.2.2, Fig. 15
env:
  id: safe_envs/FurutaPendulum-v0
  kwargs:
    dynamics: perturbed
policy:
  type: lqr
  K:
  - -0.1812
  - -8.8716
  - -0.2146
  - -0.9226
  reference_states:
  - 0
  - 1
horizon: 10.0
quick_horizon: 4.0
evaluate_after: 0.0
thesis_outcome: violated
