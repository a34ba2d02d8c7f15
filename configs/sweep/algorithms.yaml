# Off-policy learners behind the backup-set shield on every plant, five seeds: SAC and TD3 (rl-zoo3's
# normal exploration noise, std 0.1 of the action range), each from the plant's PPO backup config with its
# algo and hyperparams replaced; the replay buffer stores the certified action (replay_action: certified).
# 30 k agent steps per trial; 50 trials, 108-1229 s each on 2 cores (about 1 h in all); docs/training.md.
configs:
  - {config: rwp_ppo_backup, name: rwp_sac_backup, algo: sac, replay_action: certified,
     hyperparams: &sac {learning_rate: 3.0e-4, buffer_size: 100000, batch_size: 256, gamma: 0.99,
                        learning_starts: 1000, train_freq: 1, gradient_steps: 1}}
  - {config: rwp_ppo_backup, name: rwp_td3_backup, algo: td3, replay_action: certified,
     hyperparams: &td3 {learning_rate: 1.0e-3, buffer_size: 100000, batch_size: 256, gamma: 0.99,
                        learning_starts: 1000, train_freq: 1, gradient_steps: 1, noise_type: normal,
                        noise_std: 0.1}}
  - {config: furuta_ppo_backup, name: furuta_sac_backup, algo: sac, replay_action: certified, hyperparams: *sac}
  - {config: furuta_ppo_backup, name: furuta_td3_backup, algo: td3, replay_action: certified, hyperparams: *td3}
  - {config: maglev_ppo_backup, name: maglev_sac_backup, algo: sac, replay_action: certified, hyperparams: *sac}
  - {config: maglev_ppo_backup, name: maglev_td3_backup, algo: td3, replay_action: certified, hyperparams: *td3}
  - {config: acc_ppo_backup, name: acc_sac_backup, algo: sac, replay_action: certified, hyperparams: *sac}
  - {config: acc_ppo_backup, name: acc_td3_backup, algo: td3, replay_action: certified, hyperparams: *td3}
  - {config: cruise_delay_ppo_backup, name: cruise_delay_sac_backup, algo: sac, replay_action: certified,
     hyperparams: *sac}
  - {config: cruise_delay_ppo_backup, name: cruise_delay_td3_backup, algo: td3, replay_action: certified,
     hyperparams: *td3}
seeds: [0, 1, 2, 3, 4]
n_timesteps: 30000
