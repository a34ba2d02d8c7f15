# The MIMO magnetic levitation plate with the thesis's ECBFs (6.56), K_b per magnet as in
# section 6.3.2, on from the first step (the thesis waits 1 s for its nominal law's transient);
# random initial plate positions inside the bands; nominal dynamics.
env:
  id: safe_envs/Maglev-v0
  kwargs: {initial_state: random}
shield: {type: ecbf, gains: [[2000, 200], [2000, 200], [2000, 500]]}  # the exact QP (the default solver)
agents: [uniform, bang_bang, policy]
policy: {type: maglev_smc, lam: [50, 50, 50], eta: [30, 30, 30], phi: [0.05, 0.05, 0.05], beta: 1.5}  # section 6.3.2
hold: 0.02
episodes: 10000
batch: 2500
episode_seconds: 0.5
seed: 0
