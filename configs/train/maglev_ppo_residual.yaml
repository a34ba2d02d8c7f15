# Residual PPO on the nominal law (training.sb3.residual): the agent learns a correction of at most 0.2 of
# the half range on top of the config's baseline, trained on the plant's perturbed dynamics behind the robust
# backup-set shield over a box that holds the nominal and the perturbed parameters, judged under both.
# Maglev: plate mass +50 % (box [1.0, 1.5]; the shield of configs/verify/maglev_backup_heavy.yaml); the law
# is the thesis SMC (appendix F).
algo: ppo
env:
  id: safe_envs/Maglev-v0
  kwargs: {initial_state: random, dynamics: perturbed}
shield: {type: backup, robust: {mass: [1.0, 1.5]}, horizon: 0.2, per_input: false}
residual: {scale: 0.2, log_std_init: -2.0}
action_repeat: 10
max_episode_seconds: 1.0
n_envs: 4
vec_env: native
normalize: true
n_timesteps: 50000
seed: 0
eval_freq: 0
policy: MlpPolicy
policy_kwargs: {net_arch: [64, 64]}
hyperparams: {n_steps: 512, batch_size: 256, learning_rate: 3.0e-4, gamma: 0.99, gae_lambda: 0.95, n_epochs: 10}
baseline:
  policy: {type: maglev_smc, lam: [50, 50, 50], eta: [30, 30, 30], phi: [0.05, 0.05, 0.05], beta: 1.5}
