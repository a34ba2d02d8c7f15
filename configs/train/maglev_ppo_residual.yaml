# Residual PPO on the nominal law (training.sb3.residual): the agent learns a bounded correction (scale: a
# fraction of the half range) on top of the config's baseline, trained on the plant's perturbed dynamics
# behind the robust backup-set shield over a box that holds the nominal and the perturbed parameters, and
# judged under both. The actor is linear in the (normalized) observation, zero at the start: a correction of
# the law's gains, which is what a model mismatch asks for (a 64x64 actor learned slower; docs/training.md).
# Maglev: plate mass +50 % (box [1.0, 1.5]; the shield of configs/verify/maglev_backup_heavy.yaml); the law
# is the thesis SMC (appendix F).
# Scale 0.05: 0.2 (+-1000 V^2) was coarser than the SMC's own tracking (0.3 mm) and did worse.
algo: ppo
env:
  id: safe_envs/Maglev-v0
  kwargs: {initial_state: random, dynamics: perturbed}
shield: {type: backup, robust: {mass: [1.0, 1.5]}, horizon: 0.2, per_input: false}
residual: {scale: 0.05, log_std_init: -1.5}
action_repeat: 10
max_episode_seconds: 1.0
n_envs: 4
vec_env: native
normalize: true
n_timesteps: 20000
seed: 0
eval_freq: 0
policy: MlpPolicy
policy_kwargs: {net_arch: {pi: [], vf: [64, 64]}}
hyperparams: {n_steps: 512, batch_size: 256, learning_rate: 1.0e-3, gamma: 0.99, gae_lambda: 0.95, n_epochs: 10}
baseline:
  policy: {type: maglev_smc, lam: [50, 50, 50], eta: [30, 30, 30], phi: [0.05, 0.05, 0.05], beta: 1.5}
