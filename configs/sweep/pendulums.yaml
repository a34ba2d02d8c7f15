# Learning behind the shields on the two pendulums, five seeds: PPO without a shield, behind the thesis's
# ECBF, behind the backup-set shield, and the Lagrangian baseline (each config's own budget, 200 k agent
# steps). 40 trials, from under 1 min (no shield) to 25-55 min (the Furuta pendulum behind the backup
# shield, four times its 6.5-14 min at 50 k steps in configs/sweep/plants.yaml): about 4 h on 2 cores, or
# one Ray cluster (shieldgym sweep pendulums --address auto).
configs:
  - rwp_ppo_noshield
  - rwp_ppo_ecbf
  - rwp_ppo_backup
  - rwp_ppo_lagrangian
  - furuta_ppo_noshield
  - furuta_ppo_ecbf
  - furuta_ppo_backup
  - furuta_ppo_lagrangian
seeds: [0, 1, 2, 3, 4]
