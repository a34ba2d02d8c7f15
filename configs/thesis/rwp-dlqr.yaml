name: rwp-dlqr
title: Reaction wheel pendulum, discrete LQR (6.20), T = 0.02 s
section: 6.1.3, Fig. 10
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
horizon: 10.0
quick_horizon: 4.0
evaluate_after: 0.0
thesis_outcome: violated
