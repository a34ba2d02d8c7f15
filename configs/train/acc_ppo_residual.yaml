# Residual PPO on the nominal law (training.sb3.residual): the agent learns a bounded correction (scale: a
# fraction of the half range) on top of the config's baseline, trained on the plant's perturbed dynamics
# behind the robust backup-set shield over a box that holds the nominal and the perturbed parameters, and
# judged under both. The actor is linear in the (normalized) observation, zero at the start: a correction of
# the law's gains, which is what a model mismatch asks for (a 64x64 actor learned slower; docs/training.md).
# ACC: mass +30 %, drag coefficient +20 % (box [1.0, 1.3] x [1.0, 1.2]); the law is the CLF-CBF upper level (6.68)-(6.72).
# intervention_penalty 0.05: without it the residual leaned on the shield (0.15-0.22 of the plant steps);
# at 0.2 it kept off the shield but lost to the law by about 1 in return.
algo: ppo
env:
  id: safe_envs/AdaptiveCruise-v0
  kwargs: {initial_state: random, dynamics: perturbed}
shield: {type: backup, robust: {mass: [1.0, 1.3], drag_coefficient: [1.0, 1.2]}}
residual: {scale: 0.2, log_std_init: -1.5}
action_repeat: 10
max_episode_seconds: 60.0
n_envs: 4
vec_env: native
normalize: true
n_timesteps: 20000
intervention_penalty: 0.05
seed: 0
eval_freq: 0
policy: MlpPolicy
policy_kwargs: {net_arch: {pi: [], vf: [64, 64]}}
hyperparams: {n_steps: 512, batch_size: 256, learning_rate: 1.0e-3, gamma: 0.99, gae_lambda: 0.95, n_epochs: 10}
baseline:
  policy: {type: acc_upper, c_v: 5.0, gamma: 1.0, p_delta: 100.0, comfort: 2.0}
