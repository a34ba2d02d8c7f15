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
  type: cbf
  barriers: cbf
  gamma: 55.0
  model: linear
horizon: 10.0
quick_horizon: 4.0
evaluate_after: 0.0
thesis_outcome: held
