# SAC warm-up (SACWarmup, TorchRL SACLoss): trained from scratch during the warm-up, then updated
# off-policy on each iteration's controlled rollouts (Algorithm 1, last line).
name: sac
hidden_sizes: [256, 256]
lr: 3.0e-4
batch_size: 256
gamma: 0.99
tau: 0.005
alpha_init: 1.0
init_random_frames: 1000
frames_per_batch: 200
utd_ratio: 1.0
buffer_size: 1000000
