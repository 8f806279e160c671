# PPO warm-up (PPOWarmup, TorchRL ClipPPOLoss + GAE). PPO is on-policy, so after each iteration it
# trains on update_frames real frames of its own (as the authors' code did); they join D too.
name: ppo
hidden_sizes: [64, 64]
lr: 3.0e-4
frames_per_batch: 500
num_epochs: 10
minibatch_size: 64
clip_epsilon: 0.2
gamma: 0.99
lmbda: 0.95
entropy_coeff: 0.0
critic_coeff: 0.5
max_grad_norm: 0.5
update_frames: 200
