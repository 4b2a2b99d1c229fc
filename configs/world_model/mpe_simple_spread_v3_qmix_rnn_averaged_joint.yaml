# MPE Spread, the recurrent QMIX of RDC's recipe with the averaged policy
# (artifacts/policies/qmix_rnn_mpe_simple_spread_v3_averaged): a joint receiver world model (every
# block a receiver hears, one stream per receiver) with the receiver context, on that policy's
# delay-free roll-outs.
# torchrl-delay-train-world-model --config configs/world_model/mpe_simple_spread_v3_qmix_rnn_averaged_joint.yaml
# a registered task (torchrl_delay.envs.make_env and get_layout); with env, only the label stored in
# the checkpoints (null: the layout's task)
task: mpe/simple_spread_v3
# 'module:function' returning the env, called as f(num_envs=, seed=, max_steps=); null:
# make_env(task)
env: null
# the env's layout: a registered name or 'module:function' returning an ObservationLayout or
# GroupLayout; null: get_layout(task)
layout: null
# data-collecting policy: random, heuristic (VMAS tasks), a policy checkpoint (e.g.
# artifacts/policies/mappo_vmas_balance.pt), or 'module:function' returning a TensorDict module,
# called as f(env=env)
policy: artifacts/policies/qmix_rnn_mpe_simple_spread_v3_averaged.pt
# layout groups to model, one checkpoint each; null: every group of the layout
groups: null
# file stem of the outputs (null: the task with / replaced by _); a layout with several groups
# appends _<group>
name: mpe_simple_spread_v3_qmix_rnn_averaged_joint
# output directory
out_dir: outputs/world_models
# torch threads
threads: 1
# delay-free data collection (collect_streams)
data:
  # parallel envs (the VMAS batch, or mpe2/MaMuJoCo instances)
  num_envs: 100
  # env steps collected in total (summed over envs), rounded up to whole batches of num_envs *
  # max_steps
  frames: 100000
  # episode length in env steps
  max_steps: 25
  # keep only this last fraction of the collected time steps, in (0, 1]
  keep_last_fraction: 1.0
  # seed of the envs and of the torch RNG (random actions)
  seed: 0
# training hyperparameters (train_world_model)
train:
  # GRU hidden units (a new model only)
  hidden_size: 64
  # stacked GRU layers (a new model only)
  num_layers: 1
  # a new model also reads the receiver context ('stream', 'context') of the data (collected with
  # context=True); see torchrl_delay.filtering.models
  context: true
  # a new model is a joint receiver model: one stream per receiver holding every block (data
  # collected with joint=True); see torchrl_delay.world_model.model
  joint: true
  # maximum number of epochs
  epochs: 80
  # batches per epoch; null: as many as cover the training transitions once
  steps_per_epoch: 500
  # steps of each sub-trajectory of a batch
  slice_len: 20
  # sub-trajectories per batch
  num_slices: 64
  # Adam learning rate, decayed by a cosine to 5 % of it
  lr: 0.003
  # Adam weight decay
  weight_decay: 0.0
  # gradient-norm clip; 0 turns clipping off
  grad_clip: 1.0
  # share of env-level episodes held out for validation
  val_fraction: 0.2
  # early stopping: epochs without a relative improvement of min_delta
  patience: 80
  # relative improvement of the selection metric that counts
  min_delta: 0.001
  # if > 0, each slice's last open_loop_steps steps are also rolled out open-loop and their error
  # (normalised, divided by the step count) is added to the loss; 0 is the paper's one-step
  # objective
  open_loop_steps: 12
  # weight of the open-loop term of the loss
  open_loop_weight: 1.0
  # horizon of the validation open-loop RMSE logged each epoch
  open_loop_horizon: 12
  # metric for early stopping and the kept epoch: one_step (validation nMSE) or open_loop
  # (validation open-loop RMSE at open_loop_horizon)
  select_on: open_loop
  # seeds the split, the initialisation and the sampling
  seed: 0
