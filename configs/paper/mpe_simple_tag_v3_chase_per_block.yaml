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
# the filter this config's shipped results were measured with: R = 0.4 Q (the rule of the authors'
# reference code) and the world model for every block of gru_kalman. Remove it for the defaults: R
# from the channel's observation noise, and per block the best of the world model, the damped
# kinematic and the hold (torchrl_delay.filtering.noise, torchrl_delay.filtering.selection).
filter: {measurement_ratio: 0.4, block_models: world_model}
