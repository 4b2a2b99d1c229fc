# MAPPO on MaMuJoCo Reacher 2x1: agent_0 drives the shoulder, agent_1 the elbow (obs 7 and 10, so
# one group per agent: one actor each, every critic sees both agents' observations), with the
# task's actuation smoothing and running observation normalisation.
# Reward (gymnasium Reacher-v5): -distance(fingertip, target) - control cost per step, 50 steps.
# Train: torchrl-delay-train-policy --config configs/mappo_mamujoco_reacher_2x1.yaml
# the task the policy acts in, one of torchrl_delay.envs.TASKS
task: mamujoco/Reacher-2x1
# the algorithm, 'mappo', 'qmix' or 'chase' (picks the trainer); null means the one of this config
# class
algorithm: mappo
# file stem of the shipped policy; null means <algorithm>_<task, / as _>
name: mappo_mamujoco_reacher_2x1
# keyword arguments of torchrl_delay.envs.make_env for training and every evaluation; max_steps (the
# episode length) is required
env: {max_steps: 50}
# the agent group(s) the policy acts for; null means every group of the task layout
group: [agent_0, agent_1]
# episodes of the shipped (final, held-out) evaluation on seed eval_seed + 1
final_eval_episodes: 200
# seed of the model-selection evaluations; the final evaluation uses eval_seed + 1
eval_seed: 10000
# seed of the networks, the training env and the collection
seed: 0
# batched training envs the collector steps together
num_envs: 32
# env frames (steps x envs) of the run, resumed runs included
total_frames: 1000000
# iterations between deterministic model-selection evaluations
eval_every: 5
# episodes of each model-selection evaluation (seed eval_seed)
eval_episodes: 64
# episodes of a larger deterministic evaluation for the curve alone at every model-selection
# evaluation (seed eval_seed + 2; curve_return in the curve, not used for selection); 0: none
curve_episodes: 0
# decay per iteration of an exponential moving average of the actor's weights; > 0: every
# evaluation, the model selection and the shipped policy use the averaged weights (collection and
# learning the online ones); 0: the online weights
averaged_policy_decay: 0.0
# torch CPU threads of the training process
num_threads: 1
# train under delay (DR, + history/ages, + distillation; torchrl_delay.policies.delay_aware); null:
# the delay-free policy
delay_training: null
# env frames collected per iteration (all envs)
frames_per_batch: 6400
# passes over each collected batch
num_epochs: 10
# frames per gradient step
minibatch_size: 800
# Adam learning rate of actor and critic
lr: 0.0003
# decay the learning rate linearly to 0 over total_frames
lr_anneal: false
# gradient-norm clipping threshold
max_grad_norm: 0.5
# discount factor, in (0, 1]
gamma: 0.99
# GAE lambda, in [0, 1]
lmbda: 0.95
# PPO ratio clipping, > 0
clip_epsilon: 0.2
# weight of the entropy bonus, >= 0
entropy_coeff: 0.0
# weight of the critic loss, >= 0
critic_coeff: 0.5
# distance between value and value target
loss_critic_type: smooth_l1
# standardise the advantages of each minibatch
normalize_advantage: true
# the losses see reward x reward_scale (value targets near unit scale for long episodes); logged and
# evaluated returns stay unscaled
reward_scale: 1.0
# running observation normalisation inside actor and critic (its statistics ship in the checkpoint)
obs_norm: true
# env kwargs over env for the training env only (training-only reward weights)
train_env: {}
# training-only reward of the steps that terminate an episode; null: none
terminal_bonus: null
# the actor's MLP
actor:
  # widths of the hidden layers, input to output
  num_cells: [128, 128]
  # activation after every hidden layer
  activation: tanh
# the critic's MLP
critic:
  # widths of the hidden layers, input to output
  num_cells: [128, 128]
  # activation after every hidden layer
  activation: tanh
