name: rwp-lqr-cbf
title: Reaction wheel pendulum, LQR + CBF (6.14), gamma = 55
section: 6.1.2, Fig. 6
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
  type: cbf
  barriers: cbf
  gamma: 55.0
  model: linear
horizon: 10.0
quick_horizon: 4.0
evaluate_after: 0.0
thesis_outcome: held
notes: The CBF is designed on the linear model (6.10), as in the thesis.
