# Residual PPO on the nominal law (training.sb3.residual): the agent learns a bounded correction (scale: a
# fraction of the half range) on top of the config's baseline, trained on the plant's perturbed dynamics
# behind the robust backup-set shield over a box that holds the nominal and the perturbed parameters, and
# judged under both. The actor is linear in the (normalized) observation, zero at the start: a correction of
# the law's gains, which is what a model mismatch asks for (a 64x64 actor learned slower; docs/training.md).
# Reaction wheel: pendulum mass +30 % (box [1.0, 1.3]); the law is the thesis LQR (6.12).
algo: ppo
env:
  id: safe_envs/ReactionWheelPendulum-v0
  kwargs: {initial_state: random, dynamics: perturbed}
shield: {type: backup, robust: {pendulum_mass: [1.0, 1.3]}}
residual: {scale: 0.2, log_std_init: -1.5}
action_repeat: 10
max_episode_seconds: 2.0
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
  policy: {type: lqr, K: [-3.906, -0.599, -0.0569], reference_states: [0]}
