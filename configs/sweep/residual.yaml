# Residual PPO on the thesis laws (training.sb3.residual), five plants x five seeds, trained on the perturbed
# dynamics behind the robust backup-set shield and judged under the nominal and the perturbed dynamics, on
# the same initial states as the law behind the same shield. Each trial's budget is its config's: 20 k agent
# steps (200 k plant steps) on the pendulums, the maglev and the ACC; 100 k on the delayed car (no action
# repeat). About 40 min on 2 cores (two trials at a time); a stopped sweep continues where it was.
# References (rows without a verdict): the LQR redesigned with the thesis's Q and R (6.11), (6.38) on the
# plant's true model, what a model-based redesign reaches with the true dynamics known.
configs:
  - cruise_delay_ppo_residual
  - rwp_ppo_residual
  - acc_ppo_residual
  - furuta_ppo_residual
  - maglev_ppo_residual
seeds: [0, 1, 2, 3, 4]
references:
  - config: rwp_ppo_residual
    name: LQR redesigned on the true model + backup shield
    policy: {type: lqr_design, Q: [4.5837, 3.2058, 0.0071], R: [30.0], model: plant, reference_states: [0]}
  - config: furuta_ppo_residual
    name: LQR redesigned on the true model + backup shield
    policy: {type: lqr_design, Q: [32.8281, 131.3123, 1.3131, 8.2070], R: [1000.0], model: plant, reference_states: [0, 1]}
