name: rwp-lqr-ecbf
title: Reaction wheel pendulum, LQR + ECBF (6.15), K_b = [2000, 100]
section: 6.1.2.1, Fig. 9
env:
  id: safe_envs/ReactionWheelPendulum-v0
  kwargs: {}
policy:
  type: lqr
  K:
  - -3.906
  - -0.599
  - -0.0569
  reference_states:
  - 0
shield:
  solver: active_set  # (the exact QP these figures were made with; the default now picks by the input)
  sample_guard: false
  type: ecbf
  barriers: ecbf
  gains:
  - 2000
  - 100
  model: linear
horizon: 10.0
quick_horizon: 4.0
evaluate_after: 0.0
thesis_outcome: held
