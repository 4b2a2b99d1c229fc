# VMAS buzz_wire: the shipped MAPPO policy (teammate pos/vel are the communicated block) under delay.
task: vmas/buzz_wire
policy: results/policies/mappo_vmas_buzz_wire.pt
world_model: results/world_models/vmas_buzz_wire.pt
methods: [undelayed, stale, kinematic, gru_alone, gru_kalman]
settings: [fixed:0, fixed:2, fixed:4, fixed:6, fixed:8, fixed:10, fixed:12]
seeds: [0, 1]
episodes: 32
max_steps: 100
gamma_kinematic: 0.5
out_dir: results/buzz_wire_delay
