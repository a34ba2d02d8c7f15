# Learning behind the shields on the four plants beside the reaction wheel (the delayed car, the ACC, the
# maglev and the Furuta pendulum; the quick ones first), five seeds: PPO without a shield, behind the
# thesis's shield, behind the backup-set shield, and the Lagrangian baseline, at a quarter of the configs'
# budget: 50 k agent steps (500 k plant steps on the ACC, the maglev and the pendulum; 50 k on the delayed
# car, which has no action repeat). The backup shields are robust over the perturbed parameters (their
# configs). On the maglev, the one plant here with several inputs, the backup shield also with each input's
# own blend factor (per_input: true) beside its config's one factor for the three magnets. 85 trials; the Furuta pendulum behind the backup shield is the slowest
# (6.5-14 min a trial on a shared core). The full budget: shieldgym sweep all (about 5-8 h on 2 cores, or a
# Ray cluster with --address).
configs:
  - cruise_delay_ppo_noshield
  - cruise_delay_ppo_dcbf
  - cruise_delay_ppo_backup
  - cruise_delay_ppo_lagrangian
  - acc_ppo_noshield
  - acc_ppo_cbf
  - acc_ppo_backup
  - acc_ppo_lagrangian
  - maglev_ppo_noshield
  - maglev_ppo_ecbf
  - maglev_ppo_backup
  - maglev_ppo_lagrangian
  - config: maglev_ppo_backup
    name: maglev_ppo_backup_per_input
    shield: {type: backup, robust: {mass: [1.0, 1.5]}, horizon: 0.2, per_input: true}
  - furuta_ppo_noshield
  - furuta_ppo_ecbf
  - furuta_ppo_backup
  - furuta_ppo_lagrangian
seeds: [0, 1, 2, 3, 4]
n_timesteps: 50000
