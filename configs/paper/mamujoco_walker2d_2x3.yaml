# The paper's experiments for MaMuJoCo Walker2d 2x3 with the task's default world model: the
# receiver-context model (each agent's own joints and the torso's state at the step's two stamps; with
# one block per receiver this is also the joint receiver model), chosen by rho on validation seeds
# (results/world_models/selection/mamujoco_walker2d_2x3.md; the per-block model's runs:
# configs/paper/mamujoco_walker2d_2x3_per_block.yaml). 1000-step episodes make these the longest
# runs; at paper scale (8 seeds x 50 episodes, the task's default experiments a, b, c, every method)
# on two cores, with the per-block model's runs in the same grid:
# torchrl-delay-paper --task-config configs/paper/mamujoco_walker2d_2x3.yaml \
#     --task-config configs/paper/mamujoco_walker2d_2x3_per_block.yaml backend=process workers=2
task: mamujoco/Walker2d-2x3
policy: artifacts/policies/mappo_mamujoco_walker2d_2x3.pt
world_model: artifacts/world_models/mamujoco_Walker2d-2x3_context.pt
seeds: [0, 1, 2, 3, 4, 5, 6, 7]
episodes: 50
# the 8 seeds of a (method, setting) in one env of 400 instances (faster; the same numbers as one
# seed per roll-out up to float rounding, which over 1000 chaotic steps can move an episode:
# benchmarks/grid_speed.py)
seed_batch: 8
max_steps: 1000
gamma_kinematic: 0.5
# the filter this config's shipped results were measured with: R = 0.4 Q (the rule of the authors'
# reference code) and the world model for every block of gru_kalman. Remove it for the defaults: R
# from the channel's observation noise, and per block the best of the world model, the damped
# kinematic and the hold (torchrl_delay.filtering.noise, torchrl_delay.filtering.selection).
filter: {measurement_ratio: 0.4, block_models: world_model}
