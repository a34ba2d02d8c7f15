# The intervention penalty behind the backup-set shield on the maglev, where the learned policies lean on the
# shield at every step (intervention rate 1 in configs/sweep/plants.yaml, return about -5850 an episode of
# 2000 plant steps against -5.4 for the sliding mode law behind the same shield): its backup-shield PPO at
# that sweep's budget (50 k agent steps), three seeds, with r - c ||w_certified - w_agent|| at every plant step
# (w the squared magnet voltages, in [0, 1e4] V^2), c = 0 (the shipped config), 1e-4 and 1e-3. 9 trials,
# about 6 min each on a core of a slow host (docs/training.md).
configs:
  - maglev_ppo_backup
  - {config: maglev_ppo_backup, name: maglev_ppo_backup_penalty1e-4, intervention_penalty: 1.0e-4}
  - {config: maglev_ppo_backup, name: maglev_ppo_backup_penalty1e-3, intervention_penalty: 1.0e-3}
seeds: [0, 1, 2]
n_timesteps: 50000
