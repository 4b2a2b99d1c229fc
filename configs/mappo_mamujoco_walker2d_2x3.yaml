# MAPPO on MaMuJoCo Walker2d 2x3 (agent_0 = right leg, agent_1 = left leg, 3 joints each; obs 12 with
# agent_obsk=1), with the task's actuation smoothing (EMA alpha 0.5, torchrl_delay.envs.make_env) and
# running observation normalisation inside the actor/critic (stats ship in the checkpoint).
# Reward (gymnasium Walker2d-v5): forward velocity + 1 per healthy step - control cost; an episode ends
# when the torso falls (terminated) or after 1000 steps. Random policy ~ 0-50.
# Train: python benchmarks/train_policy.py --config configs/mappo_mamujoco_walker2d_2x3.yaml --out results/policies/
# The shipped policy is this run's best (2.36M frames; held-out 1401.7 +- 41.0 over 100 episodes; it runs
# forward and falls before the time limit). Value targets at unit scale (reward_scale 0.1) with an l2
# critic were what lifted it from the earlier plateau near 880 (smooth_l1 on returns ~300 clips the
# critic's gradient). Resuming to 4M frames (--resume ..._train_state.pt --total-frames 4000000, the
# shipped train state) did not help: best 1408 in model selection, 1370 +- 99 held-out.
task: mamujoco/Walker2d-2x3
algorithm: mappo
name: mappo_mamujoco_walker2d_2x3
seed: 0
env:
  max_steps: 1000
group: agent
obs_norm: true
num_envs: 16
frames_per_batch: 8000    # 16 envs x 500 steps
total_frames: 2400000
num_epochs: 10
minibatch_size: 1000
lr: 3.0e-4
max_grad_norm: 0.5
gamma: 0.99
lmbda: 0.95
clip_epsilon: 0.2
entropy_coeff: 0.0
critic_coeff: 0.5
loss_critic_type: l2
reward_scale: 0.1        # the losses see reward x 0.1: value targets near unit scale
lr_anneal: true          # linear to 0 over total_frames
normalize_advantage: true
actor:
  num_cells: [256, 256]
  activation: tanh
critic:
  num_cells: [256, 256]
  activation: tanh
eval_every: 5
eval_episodes: 16
final_eval_episodes: 100
eval_seed: 10000
num_threads: 1
