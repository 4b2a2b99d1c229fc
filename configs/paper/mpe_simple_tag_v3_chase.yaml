# The paper's experiments for MPE Tag with the scripted chase predators
# (artifacts/policies/chase_mpe_simple_tag_v3.pt: the QMIX predators rarely catch the prey, so their
# returns show no delay cost) and the task's default world model for them: the joint receiver model
# of the chase rule's delay-free rollouts (configs/world_model/mpe_simple_tag_v3_chase_joint.yaml),
# chosen by rho on validation seeds (results/world_models/selection/mpe_simple_tag_v3_chase.md; the
# per-block model's runs: configs/paper/mpe_simple_tag_v3_chase_per_block.yaml), 8 seeds x 50
# episodes:
# torchrl-delay-paper --task-config configs/paper/mpe_simple_tag_v3_chase.yaml
task: mpe/simple_tag_v3
run: mpe_simple_tag_v3_chase
policy: artifacts/policies/chase_mpe_simple_tag_v3.pt
world_model: artifacts/world_models/mpe_simple_tag_v3_chase_joint.pt
seeds: [0, 1, 2, 3, 4, 5, 6, 7]
episodes: 50
max_steps: 25
gamma_kinematic: 0.5
