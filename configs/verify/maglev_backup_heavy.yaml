# As maglev_backup.yaml with the thesis's "real dynamics" (plate mass +50 %) and the shield in its robust
# form: the backup rollout checked with the nominal and the +50 % plate.
env:
  id: safe_envs/Maglev-v0
  kwargs: {initial_state: random}
# horizon 0.2 s and per_input false (one common blend factor for the three magnets): the maglev's defaults
# before they became 0.3 s and the per-input blend; the 10 000 episodes of the docs were run with them
shield: {type: backup, robust: {mass: [1.0, 1.5]}, horizon: 0.2, per_input: false}
agents: [uniform, bang_bang, greedy]
hold: 0.02
mismatch: {mass: [1.5, 1.5]}
episodes: 10000
batch: 2500
episode_seconds: 0.5
seed: 0
