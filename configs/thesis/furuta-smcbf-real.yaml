name: furuta-smcbf-real
title: Furuta pendulum, LQR + SMCBF explicit, real dynamics
section: 6.2.3, Figs. 18-19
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
shield:
  sample_guard: false  # (as the closed form ran before the guard applied to every solver)
  type: smcbf
  lam: 10.0
  eta: 5.0
  phi: 0.1
  delta_max: 1.0
  solver: explicit
  model: linear
horizon: 10.0
quick_horizon: 4.0
evaluate_after: 0.0
thesis_outcome: held
