# Hazard Eidos (beyond the paper, issue 12's risk study): Eidos-10 with a penalised half-space of
# the state where a reward-greedy controller settles (EidosEnv's hazard_* arguments; docs/envs.md
# "Hazard"). Noise as the paper's text says (sec. 5.2: "only the state is noisy with 60 SNR"), none
# on the observation, so that reward_fn (penalty included) and the hazard_steps column are exact.
name: eidos
state_dim: 10
action_dim: 10
observation_dim: null
hidden_dim: 512
state_snr_db: 60.0
observation_snr_db: null
reward_snr_db: null
max_steps: 100
world_seed: 0
batch_size: []
hazard_dims: 3         # state dims of the half-space's normal (those the greedy point uses most)
hazard_offset: 0.7     # boundary at 0.7 of the way from the origin to the greedy point
hazard_penalty: 10.0   # per step ending inside (the reward network is in (-1, 1))
