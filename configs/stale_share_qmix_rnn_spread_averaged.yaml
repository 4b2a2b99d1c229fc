# The recurrent QMIX Spread agents (RDC's recipe, averaged policy), delay-free and stale at fixed
# delays 6 and 12, at RDC's test size (8 seeds x 160 episodes): the share of the delay-free return
# the stale view keeps (results/policies/stale_share.md).
task: mpe/simple_spread_v3
env: null
layout: null
run: qmix_rnn_mpe_simple_spread_v3_averaged
policy: artifacts/policies/qmix_rnn_mpe_simple_spread_v3_averaged.pt
methods: [undelayed, stale]
settings: [fixed:6, fixed:12]
seeds: [0, 1, 2, 3, 4, 5, 6, 7]
episodes: 160
max_steps: 25
out_dir: results/policies/stale_share/qmix_rnn_mpe_simple_spread_v3_averaged
