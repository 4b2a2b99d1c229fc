# Gymnasium InvertedPendulum-v5: sensor latency on a single agent, the shipped PPO policy and the
# task's default world model, which also reads the receiver's own executed actions as a known input
# (chosen by rho on validation seeds: results/world_models/selection/mujoco_inverted_pendulum.md; the
# runs of the model without actions: configs/paper/mujoco_inverted_pendulum_per_block.yaml;
# configs/world_model/mujoco_inverted_pendulum_actions.yaml), at paper scale: 8 seeds x 50 episodes
# of 300 steps, the task's default experiments (a, b, c):
# torchrl-delay-paper --task-config configs/paper/mujoco_inverted_pendulum.yaml backend=process workers=2
task: mujoco/InvertedPendulum-v5
policy: artifacts/policies/mappo_mujoco_inverted_pendulum.pt
world_model: artifacts/world_models/mujoco_InvertedPendulum-v5_actions.pt
seeds: [0, 1, 2, 3, 4, 5, 6, 7]
episodes: 50
# the 8 seeds of a (method, setting) in one env of 400 instances (faster; the same numbers as one
# seed per roll-out up to float rounding: benchmarks/grid_speed.py)
seed_batch: 8
max_steps: 300
# the filter this config's shipped results were measured with: R = 0.4 Q (the rule of the authors'
# reference code) and the world model for every block of gru_kalman. Remove it for the defaults: R
# from the channel's observation noise, and per block the best of the world model, the damped
# kinematic and the hold (torchrl_delay.filtering.noise, torchrl_delay.filtering.selection).
filter: {measurement_ratio: 0.4, block_models: world_model}
