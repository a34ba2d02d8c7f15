name: rwp-lqr-cbf-realistic
title: Reaction wheel pendulum, LQR + CBF (6.14), dead-zone 0.13 and encoder quantization
section: 6.1.2
env:
  id: safe_envs/ReactionWheelPendulum-v0
  kwargs:
    deadzone: 0.13
    encoder_noise: true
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
quick_horizon: 6.0
evaluate_after: 0.0
thesis_outcome: held
finding: >-
  Not reproduced: |alpha| passes its bound by 0.009 deg (peak 1.0018 of 0.087 rad, at t = 5.2 s), less than
  one pendulum encoder count (2 pi / 2048 rad = 0.18 deg). The CBF acts on the measured angle, which the
  quantization noise shifts by up to half a count, and the dead-zone removes the small corrections the
  CBF asks for near the bound. Without these two effects (rwp-lqr-cbf) the bound holds.
finding_outcome: violated
