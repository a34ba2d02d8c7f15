# Learning on every plant of the thesis but the pedal car, five seeds: PPO without a shield, behind the
# thesis's shield, behind the backup-set shield, and the Lagrangian baseline, at each config's budget
# (200 k agent steps). 100 trials: about 5-8 h on 2 cores (four times the trial times of
# configs/sweep/plants.yaml, two times those of rwp.yaml); on a Ray cluster: shieldgym sweep all --address auto.
configs:
  - rwp_ppo_noshield
  - rwp_ppo_ecbf
  - rwp_ppo_backup
  - rwp_ppo_lagrangian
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
