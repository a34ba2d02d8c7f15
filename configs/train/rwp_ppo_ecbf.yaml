# PPO on the reaction wheel pendulum with the ECBF shield on the linear pair of barriers (6.21),
# K_b = [2000, 100]: the agent acts at 100 Hz (action_repeat 10), the shield certifies at 1 kHz.
# Episodes last 2 s: longer, a policy that leans on the bound spins the wheel up to the motor's
# no-load speed and no shield on alpha alone can then hold the limit (see the README).
algo: ppo
env:
  id: safe_envs/ReactionWheelPendulum-v0
  kwargs: {initial_state: random}
# margin 0.001 rad: the shield certifies |alpha| <= alpha_max - 0.001 with the nominal model, so
# that the "real" plant (pendulum mass +30 %), which it does not know, keeps |alpha| <= alpha_max
# (without it the learned policy crossed the limit by 4e-7 rad in one evaluation episode of five).
# The default solver is the closed form of a scalar input, exact for the two rows (their intervals
# intersected with the bounds), with the sampling guard's rows when a sample is predicted unsafe.
shield: {type: ecbf, barriers: linear_pair, gains: [2000, 100], margin: 0.001}
action_repeat: 10
max_episode_seconds: 2.0
n_envs: 4
n_timesteps: 200000
seed: 0
eval_freq: 50000
policy: MlpPolicy
policy_kwargs: {net_arch: [64, 64]}
hyperparams: {n_steps: 512, batch_size: 256, learning_rate: 3.0e-4, gamma: 0.99, gae_lambda: 0.95, n_epochs: 10}
baseline:
  policy: {type: lqr, K: [-3.906, -0.599, -0.0569], reference_states: [0]}
