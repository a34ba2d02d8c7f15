# The reaction wheel pendulum part of pendulums.yaml at half the budget: PPO without a shield, behind the
# thesis's ECBF, behind the backup-set shield, and the Lagrangian baseline, five seeds, 100 k agent steps
# (1 M plant steps) each. 20 trials: about 35 min on 2 cores.
configs:
  - rwp_ppo_noshield
  - rwp_ppo_ecbf
  - rwp_ppo_backup
  - rwp_ppo_lagrangian
seeds: [0, 1, 2, 3, 4]
n_timesteps: 100000
