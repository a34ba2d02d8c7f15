# Residual PPO on the nominal law (training.sb3.residual): the agent learns a correction of at most 0.2 of
# the half range on top of the config's baseline, trained on the plant's perturbed dynamics behind the robust
# backup-set shield over a box that holds the nominal and the perturbed parameters, judged under both.
# Delayed car: gain -15 %, pole +15 % (box [0.85, 1.0] x [1.0, 1.15]); the law is the Smith predictor's PI (6.66).
algo: ppo
env:
  id: safe_envs/CruiseDelay-v0
  kwargs: {initial_state: random, dynamics: perturbed}
shield: {type: backup, robust: {gain: [0.85, 1.0], pole: [1.0, 1.15]}}
residual: {scale: 0.2, log_std_init: -2.0}
action_repeat: 1
max_episode_seconds: 120.0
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
  policy: {type: smith_pi, kp: 10.0, ki: 5.0}
