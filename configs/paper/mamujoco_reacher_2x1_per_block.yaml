# MaMuJoCo Reacher 2x1 with the per-block world models (one per agent group), 8 seeds x 50 episodes:
# torchrl-delay-paper --task-config configs/paper/mamujoco_reacher_2x1_per_block.yaml
task: mamujoco/Reacher-2x1
run: mamujoco_Reacher-2x1_per_block
policy: artifacts/policies/mappo_mamujoco_reacher_2x1.pt
world_model:
  agent_0: artifacts/world_models/mamujoco_Reacher-2x1_agent_0.pt
  agent_1: artifacts/world_models/mamujoco_Reacher-2x1_agent_1.pt
seeds: [0, 1, 2, 3, 4, 5, 6, 7]
episodes: 50
max_steps: 50
gamma_kinematic: 0.5
