# The paper's experiments for MaMuJoCo Reacher 2x1, 8 seeds x 50 episodes, with the task's default
# world models: the receiver-context models (one per agent group; with one block per receiver this
# is also the joint receiver model), chosen by rho on validation seeds
# (results/world_models/selection/mamujoco_reacher_2x1.md; the per-block models' runs:
# configs/paper/mamujoco_reacher_2x1_per_block.yaml):
# torchrl-delay-paper --task-config configs/paper/mamujoco_reacher_2x1.yaml
task: mamujoco/Reacher-2x1
policy: artifacts/policies/mappo_mamujoco_reacher_2x1.pt
world_model:
  agent_0: artifacts/world_models/mamujoco_Reacher-2x1_context_agent_0.pt
  agent_1: artifacts/world_models/mamujoco_Reacher-2x1_context_agent_1.pt
seeds: [0, 1, 2, 3, 4, 5, 6, 7]
episodes: 50
max_steps: 50
gamma_kinematic: 0.5
# the filter this config's shipped results were measured with: R = 0.4 Q (the rule of the authors'
# reference code) and the world model for every block of gru_kalman. Remove it for the defaults: R
# from the channel's observation noise, and per block the best of the world model, the damped
# kinematic and the hold (torchrl_delay.filtering.noise, torchrl_delay.filtering.selection).
filter: {measurement_ratio: 0.4, block_models: world_model}
