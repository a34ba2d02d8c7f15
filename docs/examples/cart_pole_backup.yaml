# The example plant of docs/adding-a-plant.md behind the backup-set shield: its saturated LQR as backup
# law, the shield's level set of it as backup set, against agents that push. The env id names the module
# that registers the plant (importable: PYTHONPATH=docs/examples).
env:
  id: cart_pole_track:examples/CartPoleTrack-v0
shield: {type: backup}
agents: [uniform, bang_bang, greedy]
hold: 0.5
episodes: 3000
batch: 1000
episode_seconds: 5.0
seed: 0
