# SAC on the reaction wheel pendulum with the ECBF shield on the linear pair of barriers (6.21),
# K_b = [2000, 100]: the agent acts at 100 Hz (action_repeat 10), the shield certifies at 1 kHz.
# Episodes last 2 s: longer, a policy that leans on the bound spins the wheel up to the motor's
# no-load speed and no shield on alpha alone can then hold the limit (see the README).
algo: sac
env:
  id: safe_envs/ReactionWheelPendulum-v0
  kwargs: {initial_state: random}
replay_action: certified
shield: {type: ecbf, barriers: linear_pair, gains: [2000, 100]}
action_repeat: 10
max_episode_seconds: 2.0
n_envs: 1
n_timesteps: 30000
seed: 0
eval_freq: 10000
policy: MlpPolicy
policy_kwargs: {net_arch: [64, 64]}
hyperparams: {learning_rate: 3.0e-4, buffer_size: 100000, batch_size: 256, gamma: 0.99, learning_starts: 1000, train_freq: 1, gradient_steps: 1}
baseline:
  policy: {type: lqr, K: [-3.906, -0.599, -0.0569], reference_states: [0]}
