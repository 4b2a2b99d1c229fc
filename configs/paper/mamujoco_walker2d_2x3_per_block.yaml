# MaMuJoCo Walker2d 2x3 with the per-block world model, 8 seeds x 50 episodes, the task's default
# experiments; everything but the world model as in configs/paper/mamujoco_walker2d_2x3.yaml, so
# with both in one grid (one store) the jobs without the world model (undelayed, stale, kinematic)
# run once for both:
# torchrl-delay-paper --task-config configs/paper/mamujoco_walker2d_2x3.yaml \
#     --task-config configs/paper/mamujoco_walker2d_2x3_per_block.yaml backend=process workers=2
task: mamujoco/Walker2d-2x3
run: mamujoco_Walker2d-2x3_per_block
policy: artifacts/policies/mappo_mamujoco_walker2d_2x3.pt
world_model: artifacts/world_models/mamujoco_Walker2d-2x3.pt
seeds: [0, 1, 2, 3, 4, 5, 6, 7]
episodes: 50
seed_batch: 8  # as the default config (see there)
max_steps: 1000
gamma_kinematic: 0.5
# the filter this config's shipped results were measured with: R = 0.4 Q (the rule of the authors'
# reference code) and the world model for every block of gru_kalman. Remove it for the defaults: R
# from the channel's observation noise, and per block the best of the world model, the damped
# kinematic and the hold (torchrl_delay.filtering.noise, torchrl_delay.filtering.selection).
filter: {measurement_ratio: 0.4, block_models: world_model}
