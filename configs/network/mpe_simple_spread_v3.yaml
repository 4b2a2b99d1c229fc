# The shipped MPE Spread QMIX policy and its joint receiver world model (the task's paper config)
# behind delays and losses replayed from ns-3 802.11n traces of 6 nodes (the 3 agents and the 3
# landmarks as sender nodes) and of 8 and 16 nodes (the same, the other nodes stations sending
# like them), 8 seeds x 64 episodes:
# torchrl-delay-experiment --config configs/network/mpe_simple_spread_v3.yaml
task: mpe/simple_spread_v3
policy: artifacts/policies/qmix_mpe_simple_spread_v3.pt
world_model: artifacts/world_models/mpe_simple_spread_v3_joint.pt
methods: [undelayed, stale, kinematic, gru_alone, gru_kalman]
settings:
  - trace:artifacts/network/n6_10hz.npz
  - trace:artifacts/network/n6_10hz_load.npz
  - trace:artifacts/network/n6_50hz.npz
  - trace:artifacts/network/n6_50hz_load.npz
  - trace:artifacts/network/n8_50hz_load.npz
  - trace:artifacts/network/n16_10hz.npz
seeds: [0, 1, 2, 3, 4, 5, 6, 7]
episodes: 64
max_steps: 25
gamma_kinematic: 0.5
out_dir: results/network/mpe_simple_spread_v3
# the filter this config's shipped results were measured with: R = 0.4 Q (the rule of the authors'
# reference code) and the world model for every block of gru_kalman. Remove it for the defaults: R
# from the channel's observation noise, and per block the best of the world model, the damped
# kinematic and the hold (torchrl_delay.filtering.noise, torchrl_delay.filtering.selection).
filter: {measurement_ratio: 0.4, block_models: world_model}
