name: maglev-ecbf-real
title: MAGLEV, SMC + three ECBFs (6.55), plate mass +50 %
section: 6.3.2, Fig. 25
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
  type: ecbf
  gains:
  - - 2000
    - 200
  - - 2000
    - 200
  - - 2000
    - 500
  active_after: 1.0
horizon: 10.0
quick_horizon: 3.5
evaluate_after: 1.0
thesis_outcome: violated
