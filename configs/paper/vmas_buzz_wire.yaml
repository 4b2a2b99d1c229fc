# The paper's experiments for VMAS buzz_wire, 8 seeds x 50 episodes:
# torchrl-delay-paper --task-config configs/paper/vmas_buzz_wire.yaml
task: vmas/buzz_wire
policy: artifacts/policies/mappo_vmas_buzz_wire.pt
world_model: artifacts/world_models/vmas_buzz_wire.pt
seeds: [0, 1, 2, 3, 4, 5, 6, 7]
episodes: 50
max_steps: 100
gamma_kinematic: 0.5
# the filter this config's shipped results were measured with: R = 0.4 Q (the rule of the authors'
# reference code) and the world model for every block of gru_kalman. Remove it for the defaults: R
# from the channel's observation noise, and per block the best of the world model, the damped
# kinematic and the hold (torchrl_delay.filtering.noise, torchrl_delay.filtering.selection).
filter: {measurement_ratio: 0.4, block_models: world_model}
