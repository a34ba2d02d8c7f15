# Residual PPO on the nominal law (training.sb3.residual): the agent learns a bounded correction (scale: a
# fraction of the half range) on top of the config's baseline, trained on the plant's perturbed dynamics
# behind the robust backup-set shield over a box that holds the nominal and the perturbed parameters, and
# judged under both. The actor is linear in the (normalized) observation, zero at the start: a correction of
# the law's gains, which is what a model mismatch asks for (a 64x64 actor learned slower; docs/training.md).
# Furuta pendulum: arm mass +65.14 % (box [1.0, 1.6514]); the law is the thesis LQR (6.39).
algo: ppo
env:
  id: safe_envs/FurutaPendulum-v0
  kwargs: {initial_state: random, dynamics: perturbed}
shield: {type: backup, robust: {arm_mass: [1.0, 1.6514]}}
residual: {scale: 0.2, log_std_init: -1.5}
action_repeat: 10
max_episode_seconds: 4.0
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
  policy: {type: lqr, K: [-0.1812, -8.8716, -0.2146, -0.9226], reference_states: [0, 1]}
