# VMAS balance: random delays (RDC's in/out-of-distribution ranges), bursty loss and observation noise.
task: vmas/balance
policy: artifacts/policies/mappo_vmas_balance.pt
world_model: artifacts/world_models/vmas_balance.pt
methods: [undelayed, stale, kinematic, gru_alone, gru_kalman]
settings: [uniform:3:9, uniform:6:12, fixed:6+ge:0.1:4, fixed:6+ge:0.3:4, fixed:6+noise:0.1, fixed:6+noise:0.2, fixed:12+noise:0.2]
seeds: [0, 1]
episodes: 32
max_steps: 100
gamma_kinematic: 0.5
out_dir: outputs/balance_random_loss_noise
# the filter this config's shipped results were measured with: R = 0.4 Q (the rule of the authors'
# reference code) and the world model for every block of gru_kalman. Remove it for the defaults: R
# from the channel's observation noise, and per block the best of the world model, the damped
# kinematic and the hold (torchrl_delay.filtering.noise, torchrl_delay.filtering.selection).
filter: {measurement_ratio: 0.4, block_models: world_model}
