# vmas/balance MAPPO, delay-aware retraining: DR + H + KD (plus distillation from mappo_vmas_balance);
# trained with per-packet delays uniform on 0..6 steps, 540000 frames (1x the delay-free run's 540000).
# Train: torchrl-delay-train-policy --config configs/retrained/mappo_vmas_balance_dr_h_kd_max6.yaml --out artifacts/policies/retrained
# the task the policy acts in, one of torchrl_delay.envs.TASKS
task: vmas/balance
# the algorithm, 'mappo', 'qmix' or 'chase' (picks the trainer); null means the one of this config
# class
algorithm: mappo
# file stem of the shipped policy; null means <algorithm>_<task, / as _>
name: mappo_vmas_balance_dr_h_kd_max6
# keyword arguments of torchrl_delay.envs.make_env for training and every evaluation; max_steps (the
# episode length) is required
env: {max_steps: 100}
# the agent group(s) the policy acts for; null means every group of the task layout
group: agents
# episodes of the shipped (final, held-out) evaluation on seed eval_seed + 1
final_eval_episodes: 500
# seed of the model-selection evaluations; the final evaluation uses eval_seed + 1
eval_seed: 10000
# seed of the networks, the training env and the collection
seed: 0
# batched training envs the collector steps together
num_envs: 60
# env frames (steps x envs) of the run, resumed runs included
total_frames: 540000
# iterations between deterministic model-selection evaluations
eval_every: 5
# episodes of each model-selection evaluation (seed eval_seed)
eval_episodes: 100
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
delay_training:
  # [low, high]: the training channel's per-packet delay, uniform on low..high steps
  delay: [0, 6]
  # how the delay is drawn on [low, high]: uniform (each packet its own delay,
  # torchrl_delay.channel.UniformDelay) or rdc (RDC's draws: a receiver-side age per receiver and
  # block each step, growing by at most 1, RDCUniformDelay; RDC trains on rdc [3, 9])
  draws: uniform
  # delayed observations the policy reads (1: the current delayed view only)
  history: 9
  # the policy also reads every block's age (steps / delay[1])
  ages: true
  # a delay-free policy checkpoint distilled from (on the true observation); null: none
  teacher: artifacts/policies/mappo_vmas_balance.pt
  # weight of the distillation loss, > 0
  kd_coeff: 1.0
  # the MAPPO critic / QMIX mixer read the true (undelayed) observations
  privileged_critic: true
# env frames collected per iteration (all envs)
frames_per_batch: 6000
# passes over each collected batch
num_epochs: 30
# frames per gradient step
minibatch_size: 400
# Adam learning rate of actor and critic
lr: 0.0003
# decay the learning rate linearly to 0 over total_frames
lr_anneal: false
# gradient-norm clipping threshold
max_grad_norm: 1.0
# discount factor, in (0, 1]
gamma: 0.99
# GAE lambda, in [0, 1]
lmbda: 0.9
# PPO ratio clipping, > 0
clip_epsilon: 0.2
# weight of the entropy bonus, >= 0
entropy_coeff: 0.0001
# weight of the critic loss, >= 0
critic_coeff: 1.0
# distance between value and value target
loss_critic_type: smooth_l1
# standardise the advantages of each minibatch
normalize_advantage: false
# the losses see reward x reward_scale (value targets near unit scale for long episodes); logged and
# evaluated returns stay unscaled
reward_scale: 1.0
# running observation normalisation inside actor and critic (its statistics ship in the checkpoint)
obs_norm: false
# env kwargs over env for the training env only (training-only reward weights)
train_env: {}
# training-only reward of the steps that terminate an episode; null: none
terminal_bonus: null
# the actor's MLP
actor:
  # widths of the hidden layers, input to output
  num_cells: [256, 256]
  # activation after every hidden layer
  activation: tanh
# the critic's MLP
critic:
  # widths of the hidden layers, input to output
  num_cells: [256, 256]
  # activation after every hidden layer
  activation: tanh
