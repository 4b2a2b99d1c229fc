# The paper's experiments for MPE Spread, 8 seeds x 50 episodes, with the task's default world model:
# the joint receiver model, chosen by rho on validation seeds
# (results/world_models/selection/mpe_simple_spread_v3.md; the per-block model's runs:
# configs/paper/mpe_simple_spread_v3_per_block.yaml):
# torchrl-delay-paper --task-config configs/paper/mpe_simple_spread_v3.yaml
task: mpe/simple_spread_v3
policy: artifacts/policies/qmix_mpe_simple_spread_v3.pt
world_model: artifacts/world_models/mpe_simple_spread_v3_joint.pt
seeds: [0, 1, 2, 3, 4, 5, 6, 7]
episodes: 50
max_steps: 25
gamma_kinematic: 0.5
