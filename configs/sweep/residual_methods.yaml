# The other rows of the residual comparison on the two quickest plants (the reaction wheel and the delayed
# car), five seeds, each config's own budget, trained on the perturbed dynamics behind the same robust
# backup-set shield as configs/sweep/residual.yaml and judged under both dynamics: residual SAC (a linear
# actor started at the law, as the residual PPO), PPO from scratch (no residual, the 64x64 actor of the
# other training configs), and the Lagrangian baseline on the residual. About 50 min on 2 cores (SAC on the
# delayed car is most of it).
configs:
  - config: rwp_ppo_residual
    name: rwp_sac_residual
    algo: sac
    policy_kwargs: {net_arch: {pi: [], qf: [64, 64]}}
    hyperparams: {learning_rate: 1.0e-3, batch_size: 256, learning_starts: 1000, gamma: 0.99}
  - config: rwp_ppo_residual
    name: rwp_ppo_scratch
    residual: null
    policy_kwargs: {net_arch: [64, 64]}
    hyperparams: {n_steps: 512, batch_size: 256, learning_rate: 3.0e-4, gamma: 0.99, gae_lambda: 0.95, n_epochs: 10}
  - config: rwp_ppo_residual
    name: rwp_ppo_lagrangian_residual
    lagrangian: {cost_limit: 0.0}
  - config: cruise_delay_ppo_residual
    name: cruise_delay_sac_residual
    algo: sac
    policy_kwargs: {net_arch: {pi: [], qf: [64, 64]}}
    hyperparams: {learning_rate: 1.0e-3, batch_size: 256, learning_starts: 1000, gamma: 0.99}
  - config: cruise_delay_ppo_residual
    name: cruise_delay_ppo_scratch
    residual: null
    policy_kwargs: {net_arch: [64, 64]}
    hyperparams: {n_steps: 512, batch_size: 256, learning_rate: 3.0e-4, gamma: 0.99, gae_lambda: 0.95, n_epochs: 10}
  - config: cruise_delay_ppo_residual
    name: cruise_delay_ppo_lagrangian_residual
    lagrangian: {cost_limit: 0.0}
seeds: [0, 1, 2, 3, 4]
