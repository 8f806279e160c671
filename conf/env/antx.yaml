# AntX (paper sec. 5.1, Table 1): AntXEnv arguments; `name` selects the class.
name: antx
batch_size: []
num_threads: null
max_steps: 100
reset_noise_scale: 0.1
