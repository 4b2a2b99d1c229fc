# MPE Tag with the scripted chase predators and the per-block world model, 8 seeds x 50 episodes:
# torchrl-delay-paper --task-config configs/paper/mpe_simple_tag_v3_chase_per_block.yaml
task: mpe/simple_tag_v3
run: mpe_simple_tag_v3_chase_per_block
policy: artifacts/policies/chase_mpe_simple_tag_v3.pt
world_model: artifacts/world_models/mpe_simple_tag_v3_chase.pt
seeds: [0, 1, 2, 3, 4, 5, 6, 7]
episodes: 50
max_steps: 25
gamma_kinematic: 0.5
