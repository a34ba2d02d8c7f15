name: rwp-lqr
title: Reaction wheel pendulum, LQR (6.13)
section: 6.1.2, Fig. 5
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
horizon: 10.0
quick_horizon: 4.0
evaluate_after: 0.0
thesis_outcome: violated
notes: The printed gains (6.12); its third entry does not follow from (6.11) (a misprint), the printed value is
  what the thesis ran.
