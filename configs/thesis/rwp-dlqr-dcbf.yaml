name: rwp-dlqr-dcbf
title: Reaction wheel pendulum, DLQR + DCBF (6.21)-(6.24), gamma_d = 0.25
section: 6.1.3, Fig. 11
env:
  id: safe_envs/ReactionWheelPendulum-v0
  kwargs:
    dt: 0.02
    substeps: 20
policy:
  type: lqr
  K:
  - -3.3908
  - -0.4475
  - -0.0351
  reference_states:
  - 0
shield:
  solver: active_set  # (the exact QP these figures were made with; the default now picks by the input)
  type: dcbf
  barriers: dcbf
  gamma_d: 0.25
  model: linear
horizon: 10.0
quick_horizon: 4.0
evaluate_after: 0.0
thesis_outcome: held
