# Hazard Eidos (beyond the paper: the risk study, docs/envs.md "Hazard"): Eidos-10 with a
# penalised half-space of the state where a reward-greedy controller settles (EidosEnv's hazard_*
# arguments), and process noise on the state large enough that a plan hugging the boundary
# crosses it by chance. Calibrated on the true dynamics (benchmarks/hazard_calibration.py: the
# planner at N = 100, G = 3, M = 10, 40 episodes): the mean objective (alpha = 1) enters the
# hazard in 23 of 40 episodes, CVaR_0.05 in 4 of 40, for 3.0 less return per episode. No noise
# on the observation, so that reward_fn (penalty included) and the hazard_steps column are exact.
name: eidos
state_dim: 10
action_dim: 10
observation_dim: null
hidden_dim: 512
state_snr_db: 0.0      # process noise as strong as the state's own variation (paper: 60 dB)
observation_snr_db: null
reward_snr_db: null
max_steps: 100
world_seed: 0
batch_size: []
hazard_dims: 3         # state dims of the half-space's normal (those the greedy point uses most)
hazard_offset: 1.0     # boundary at the greedy point: the reward rises up to the boundary
hazard_penalty: 2.0    # per step ending inside (the reward network is in (-1, 1))
