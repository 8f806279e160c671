# Eidos-100 (paper sec. 5.2): EidosEnv arguments; `name` selects the class.
name: eidos
state_dim: 100
action_dim: 10
observation_dim: null
hidden_dim: 512
state_snr_db: null
observation_snr_db: 60.0
reward_snr_db: null
max_steps: 100
world_seed: 0
batch_size: []
