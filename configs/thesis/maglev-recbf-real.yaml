name: maglev-recbf-real
title: MAGLEV, SMC + three RECBFs (6.57), plate mass +50 %
section: 6.3.3, Fig. 26
env:
  id: safe_envs/Maglev-v0
  kwargs:
    dynamics: perturbed
policy:
  type: maglev_smc
  lam:
  - 50
  - 50
  - 50
  eta:
  - 30
  - 30
  - 30
  phi:
  - 0.05
  - 0.05
  - 0.05
  beta: 1.5
shield:
  solver: active_set  # (the exact QP these figures were made with; the default now picks by the input)
  sample_guard: false
  type: recbf
  gains:
  - - 2000
    - 200
  - - 2000
    - 200
  - - 2000
    - 500
  delta1_max: 0.05
  delta2_max: 0.9
  active_after: 1.0
horizon: 10.0
quick_horizon: 3.5
evaluate_after: 1.0
thesis_outcome: held
notes: RECBF in its worst-case form (two rows per barrier), see the notes on (4.4)-(4.5).
