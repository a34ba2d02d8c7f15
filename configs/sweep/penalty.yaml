# Does a price on the shield's corrections stop the learner leaning on the backup-set shield? The reaction
# wheel sweep's backup-shield PPO (configs/sweep/rwp.yaml: 100 k agent steps, five seeds; intervention rate
# 0.82) with the intervention penalty r - c ||u_certified - u_agent|| at every plant step (the action in
# [-1, 1] N m, the reward -(e / alpha_max)^2 - 0.01 u^2 per plant step), c = 0 (the shipped config), 0.1 and
# 1. 15 trials, 2-3 min each on a core (docs/training.md).
configs:
  - rwp_ppo_backup
  - {config: rwp_ppo_backup, name: rwp_ppo_backup_penalty0.1, intervention_penalty: 0.1}
  - {config: rwp_ppo_backup, name: rwp_ppo_backup_penalty1, intervention_penalty: 1.0}
seeds: [0, 1, 2, 3, 4]
n_timesteps: 100000
