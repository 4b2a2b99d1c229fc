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
