name: furuta-ecbf-nominal
title: Furuta pendulum, LQR + ECBF explicit, K_b = [1100, 50], nominal dynamics
section: 6.2.2, Figs. 16-17
env:
  id: safe_envs/FurutaPendulum-v0
  kwargs: {}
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
  type: ecbf
  gains:
  - 1100
  - 50
  solver: explicit
  c_e: 0.0
  model: linear
horizon: 10.0
quick_horizon: 4.0
evaluate_after: 0.0
thesis_outcome: held
