# Residual PPO on the nominal law (training.sb3.residual): the agent learns a bounded correction (scale: a
# fraction of the half range) on top of the config's baseline, trained on the plant's perturbed dynamics
# behind the robust backup-set shield over a box that holds the nominal and the perturbed parameters, and
# judged under both. The actor is linear in the (normalized) observation, zero at the start: a correction of
# the law's gains, which is what a model mismatch asks for (a 64x64 actor learned slower; docs/training.md).
# Delayed car: gain -15 %, pole +15 % (box [0.85, 1.0] x [1.0, 1.15]); the law is the Smith predictor's PI (6.66).
# No action repeat: 100 k agent steps (plant steps); intervention_penalty 0.002: the law itself leans on
# the shield at 0.21 of the plant steps.
algo: ppo
env:
  id: safe_envs/CruiseDelay-v0
  kwargs: {initial_state: random, dynamics: perturbed}
shield: {type: backup, robust: {gain: [0.85, 1.0], pole: [1.0, 1.15]}}
residual: {scale: 0.2, log_std_init: -1.5}
action_repeat: 1
max_episode_seconds: 120.0
n_envs: 4
vec_env: native
normalize: true
n_timesteps: 100000
intervention_penalty: 0.002
seed: 0
eval_freq: 0
policy: MlpPolicy
policy_kwargs: {net_arch: {pi: [], vf: [64, 64]}}
hyperparams: {n_steps: 512, batch_size: 256, learning_rate: 1.0e-3, gamma: 0.99, gae_lambda: 0.95, n_epochs: 10}
baseline:
  policy: {type: smith_pi, kp: 10.0, ki: 5.0}
