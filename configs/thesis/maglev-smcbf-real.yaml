name: maglev-smcbf-real
title: MAGLEV, SMC + three SMCBFs (6.58), plate mass +50 %
section: 6.3.4, Fig. 27
env:
  id: safe_envs/Maglev-v0
  kwargs:
    dynamics: perturbed
    dt: 2.0e-05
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
  type: smcbf
  lam: 50.0
  eta: 200.0
  phi: 0.003
  delta_max: 10.0
  active_after: 1.0
horizon: 6.0
quick_horizon: 3.5
evaluate_after: 1.0
thesis_outcome: held
notes: 'Inside its boundary layer the SMCBF acts like an ECBF with poles near -50 and -70,000 rad/s (h is of order
  1e-4 m^2): it needs a 20 us control period; the plant runs at that period.'
finding: >-
  Not reproduced to our tolerance: at a 20 us control period the plate positions peak at 1.0001 of their
  band (1.4 um past it, worst h = -2.8e-8 m^2) during the first excursion of the heave reference (t < 3.5 s);
  the thesis's figure shows them at the bound. The SMCBF row is stiff (effective pole near -70,000 rad/s)
  and the shield reports it cannot certify the next sample on many steps (the notes on the thesis report
  that it diverges at a 0.5 ms period).
finding_outcome: violated
