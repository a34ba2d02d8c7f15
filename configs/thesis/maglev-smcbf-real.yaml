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
  type: smcbf
  lam: 50.0
  eta: 200.0
  phi: 0.003
  delta_max: 10.0
  active_after: 1.0
horizon: 6.0
quick_horizon: 3.2
evaluate_after: 1.0
thesis_outcome: held
notes: 'Inside its boundary layer the SMCBF acts like an ECBF with poles near -50 and -70,000 rad/s (h is of order
  1e-4 m^2): it needs a 20 us control period; the plant runs at that period.'
