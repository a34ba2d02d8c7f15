# PPO on the car with the 0.5 s throttle delay (6.4.2) behind the thesis's shield, the DCBF (6.73) on the Smith-predicted state; otherwise
# as cruise_delay_ppo_noshield.yaml.
algo: ppo
env:
  id: safe_envs/CruiseDelay-v0
  kwargs: {initial_state: random}
shield: {type: dcbf, gamma_d: 0.1, state: smith}
action_repeat: 1
max_episode_seconds: 120.0
n_envs: 4
n_timesteps: 200000
seed: 0
eval_freq: 50000
policy: MlpPolicy
policy_kwargs: {net_arch: [64, 64]}
hyperparams: {n_steps: 512, batch_size: 256, learning_rate: 3.0e-4, gamma: 0.99, gae_lambda: 0.95, n_epochs: 10}
baseline:
  policy: {type: smith_pi, kp: 10.0, ki: 5.0}
