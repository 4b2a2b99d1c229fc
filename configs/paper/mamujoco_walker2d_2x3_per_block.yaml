# MaMuJoCo Walker2d 2x3 with the per-block world model, 8 seeds x 50 episodes:
# torchrl-delay-paper --task-config configs/paper/mamujoco_walker2d_2x3_per_block.yaml
task: mamujoco/Walker2d-2x3
run: mamujoco_Walker2d-2x3_per_block
policy: artifacts/policies/mappo_mamujoco_walker2d_2x3.pt
world_model: artifacts/world_models/mamujoco_Walker2d-2x3.pt
seeds: [0, 1, 2, 3, 4, 5, 6, 7]
episodes: 50
max_steps: 1000
gamma_kinematic: 0.5
