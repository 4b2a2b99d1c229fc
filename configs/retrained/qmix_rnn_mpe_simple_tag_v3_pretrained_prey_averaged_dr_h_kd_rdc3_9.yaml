# mpe/simple_tag_v3 QMIX, delay-aware retraining: DR + H + KD (plus distillation from qmix_rnn_mpe_simple_tag_v3_pretrained_prey_averaged);
# trained with RDC's delays on 3..9 steps (draws: rdc, the evaluation's rdc:3:9), 5049600 frames (1x the delay-free run's 5049600).
# Train: torchrl-delay-train-policy --config configs/retrained/qmix_rnn_mpe_simple_tag_v3_pretrained_prey_averaged_dr_h_kd_rdc3_9.yaml --out artifacts/policies/retrained
# the task the policy acts in, one of torchrl_delay.envs.TASKS
task: mpe/simple_tag_v3
# the algorithm, 'mappo', 'qmix' or 'chase' (picks the trainer); null means the one of this config
# class
algorithm: qmix
# file stem of the shipped policy; null means <algorithm>_<task, / as _>
name: qmix_rnn_mpe_simple_tag_v3_pretrained_prey_averaged_dr_h_kd_rdc3_9
# keyword arguments of torchrl_delay.envs.make_env for training and every evaluation; max_steps (the
# episode length) is required
env: {max_steps: 25, prey: pretrained}
# the agent group(s) the policy acts for; null means every group of the task layout
group: adversary
# episodes of the shipped (final, held-out) evaluation on seed eval_seed + 1
final_eval_episodes: 500
# seed of the model-selection evaluations; the final evaluation uses eval_seed + 1
eval_seed: 10000
# seed of the networks, the training env and the collection
seed: 0
# batched training envs the collector steps together
num_envs: 32
# env frames (steps x envs) of the run, resumed runs included
total_frames: 5049600
# iterations between deterministic model-selection evaluations
eval_every: 10
# episodes of each model-selection evaluation (seed eval_seed)
eval_episodes: 100
# episodes of a larger deterministic evaluation for the curve alone at every model-selection
# evaluation (seed eval_seed + 2; curve_return in the curve, not used for selection); 0: none
curve_episodes: 0
# decay per iteration of an exponential moving average of the actor's weights; > 0: every
# evaluation, the model selection and the shipped policy use the averaged weights (collection and
# learning the online ones); 0: the online weights
averaged_policy_decay: 0.99
# torch CPU threads of the training process
num_threads: 1
# train under delay (DR, + history/ages, + distillation; torchrl_delay.policies.delay_aware); null:
# the delay-free policy
delay_training:
  # [low, high]: the training channel's per-packet delay, uniform on low..high steps
  delay: [3, 9]
  # how the delay is drawn on [low, high]: uniform (each packet its own delay,
  # torchrl_delay.channel.UniformDelay) or rdc (RDC's draws: a receiver-side age per receiver and
  # block each step, growing by at most 1, RDCUniformDelay; RDC trains on rdc [3, 9])
  draws: rdc
  # delayed observations the policy reads (1: the current delayed view only)
  history: 9
  # the policy also reads every block's age (steps / delay[1])
  ages: true
  # a delay-free policy checkpoint distilled from (on the true observation); null: none
  teacher: artifacts/policies/qmix_rnn_mpe_simple_tag_v3_pretrained_prey_averaged.pt
  # weight of the distillation loss, > 0
  kd_coeff: 1.0
  # the MAPPO critic / QMIX mixer read the true (undelayed) observations
  privileged_critic: true
# replay capacity in episodes (pymarl buffer_size)
buffer_episodes: 5000
# episodes per gradient step (pymarl batch_size)
batch_episodes: 32
# gradient steps per collected batch of num_envs episodes
updates_per_batch: 4
# episodes in the buffer before the first update
learning_starts_episodes: 32
# Adam learning rate
lr: 0.001
# gradient-norm clipping threshold
max_grad_norm: 10.0
# discount factor, in (0, 1]
gamma: 0.99
# the TD target bootstraps through the episode's time limit (true) or the time limit ends the value
# like a termination (false: pymarl/RDC's MPE runner, terminated = terminated or truncated)
bootstrap_time_limit: false
# the TD target: one-step or TD(lambda) along each episode
value_estimator: td_lambda
# TD(lambda)'s lambda, in [0, 1] (pymarl td_lambda)
lmbda: 0.6
# distance between mixed Q and its target
loss_function: l2
# double-DQN target: online argmax, target network's value
double_q: true
# the team reward the loss sees is multiplied by this
reward_scale: 1.0
# the loss sees (reward - running mean) / running std, the statistics updated on every sampled batch
# (pymarl's standardise_rewards)
standardise_rewards: true
# potential-based reward shaping (training only); null: none
shaping: null
# exploration epsilon at frame 0, in [0, 1]
eps_init: 1.0
# exploration epsilon after eps_anneal_frames, in [0, 1]
eps_end: 0.05
# env frames of the linear epsilon decay
eps_anneal_frames: 50000
# hard copies every target_update_interval steps, or soft (Polyak) updates
target_update: hard
# gradient steps between hard target updates
target_update_interval: 25
# Polyak rate of soft target updates, in (0, 1]
target_tau: 0.01
# the agent Q network
agent:
  # widths of the hidden layers, input to output
  num_cells: [64]
  # activation after every hidden layer
  activation: relu
  # append a one-hot agent index to each agent's observation
  agent_id: true
  # 0: a feed-forward agent; > 0: a recurrent agent (the MLP, then a GRU cell of this width, then a
  # linear Q head: pymarl's RNN agent with num_cells [64], rnn_hidden_dim 64)
  rnn_hidden_dim: 64
# the mixer
mixer:
  # width of the mixing layer
  embed_dim: 32
  # layers of the hypernetworks of the mixing weights: 1 (linear in the state, TorchRL's QMixer) or
  # 2 (hypernet_embed hidden units and a ReLU, pymarl's hypernet_layers 2)
  hypernet_layers: 2
  # hidden width of 2-layer hypernetworks (pymarl's 64)
  hypernet_embed: 64
