# The shipped VMAS balance MAPPO policy and GRU world model behind delays and losses replayed from
# ns-3 802.11n traces of 6 nodes (the 3 agents, the package and the line as sender nodes, and one
# more station sending like the others) and of 8 and 16 nodes (the other nodes stations sending
# like them), 4 seeds x 32 episodes:
# torchrl-delay-experiment --config configs/network/vmas_balance.yaml
task: vmas/balance
policy: artifacts/policies/mappo_vmas_balance.pt
world_model: artifacts/world_models/vmas_balance.pt
methods: [undelayed, stale, kinematic, gru_alone, gru_kalman]
settings:
  - trace:artifacts/network/n6_10hz.npz
  - trace:artifacts/network/n6_10hz_load.npz
  - trace:artifacts/network/n6_50hz.npz
  - trace:artifacts/network/n6_50hz_load.npz
  - trace:artifacts/network/n8_50hz_load.npz
  - trace:artifacts/network/n16_10hz.npz
seeds: [0, 1, 2, 3]
episodes: 32
max_steps: 100
gamma_kinematic: 0.5
out_dir: results/network/vmas_balance
# the filter this config's shipped results were measured with: R = 0.4 Q (the rule of the authors'
# reference code) and the world model for every block of gru_kalman. Remove it for the defaults: R
# from the channel's observation noise, and per block the best of the world model, the damped
# kinematic and the hold (torchrl_delay.filtering.noise, torchrl_delay.filtering.selection).
filter: {measurement_ratio: 0.4, block_models: world_model}
