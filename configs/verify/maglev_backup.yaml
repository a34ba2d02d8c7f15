# The MIMO magnetic levitation plate behind the backup-set shield: the discrete LQR at the bands'
# centres clipped to 0 <= w <= w_max (the magnets only pull) as backup law. Nominal dynamics.
env:
  id: safe_envs/Maglev-v0
  kwargs: {initial_state: random}
shield: {type: backup}
agents: [uniform, bang_bang, greedy, policy]
policy: {type: maglev_smc, lam: [50, 50, 50], eta: [30, 30, 30], phi: [0.05, 0.05, 0.05], beta: 1.5}  # section 6.3.2
hold: 0.02
episodes: 10000
batch: 2500
episode_seconds: 0.5
seed: 0
