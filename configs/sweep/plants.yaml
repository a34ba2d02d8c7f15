# Learning behind the shields on the four plants beside the reaction wheel (the Furuta pendulum, the maglev,
# the ACC and the delayed car), five seeds: PPO without a shield, behind the thesis's shield, behind the
# backup-set shield, and the Lagrangian baseline, at a quarter of the configs' budget: 50 k agent steps
# (500 k plant steps on the pendulum, the maglev and the ACC; 50 k on the delayed car, which has no action
# repeat). 80 trials: about 1.5 h on 2 cores. The full budget: shieldgym sweep all (about 8 h on 2 cores,
# or a Ray cluster with --address).
configs:
  - furuta_ppo_noshield
  - furuta_ppo_ecbf
  - furuta_ppo_backup
  - furuta_ppo_lagrangian
  - maglev_ppo_noshield
  - maglev_ppo_ecbf
  - maglev_ppo_backup
  - maglev_ppo_lagrangian
  - acc_ppo_noshield
  - acc_ppo_cbf
  - acc_ppo_backup
  - acc_ppo_lagrangian
  - cruise_delay_ppo_noshield
  - cruise_delay_ppo_dcbf
  - cruise_delay_ppo_backup
  - cruise_delay_ppo_lagrangian
seeds: [0, 1, 2, 3, 4]
n_timesteps: 50000
