# The plug-in filter in front of the recurrent QMIX Tag predators of RDC's recipe with the averaged
# policy (artifacts/policies/qmix_rnn_mpe_simple_tag_v3_pretrained_prey_averaged.pt: 212.2 on RDC's
# scale, RDC's QMIX 213.4; results/policies/qmix_diagnosis.md), with the joint receiver world model
# of that policy's delay-free roll-outs
# (configs/world_model/mpe_simple_tag_v3_pretrained_prey_qmix_rnn_averaged_joint.yaml), the filter's
# defaults (R from the channel, the best model per block), 8 seeds x 160 episodes (RDC's test size,
# 1280 episodes per setting):
# torchrl-delay-paper --task-config configs/paper/mpe_simple_tag_v3_pretrained_prey_qmix_rnn_averaged.yaml
# the task's env with the pretrained prey, and Tag's layout
task: null
env: torchrl_delay.envs.prey:make_tag_env
layout: mpe/simple_tag_v3
run: mpe_simple_tag_v3_pretrained_prey_qmix_rnn_averaged
policy: artifacts/policies/qmix_rnn_mpe_simple_tag_v3_pretrained_prey_averaged.pt
world_model: artifacts/world_models/mpe_simple_tag_v3_pretrained_prey_qmix_rnn_averaged_joint.pt
seeds: [0, 1, 2, 3, 4, 5, 6, 7]
episodes: 160
max_steps: 25
gamma_kinematic: 0.5
