# DDPG warm-up (DDPGWarmup, TorchRL DDPGLoss + Gaussian exploration): trained from scratch during
# the warm-up, then updated off-policy on each iteration's controlled rollouts (Algorithm 1, last
# line), as the SAC warm-up. Sizes as conf/warmup/sac.yaml; the model-free baseline's values
# (TorchRL's DDPG config) are in conf/algo/ddpg.yaml.
name: ddpg
hidden_sizes: [256, 256]
lr_actor: 3.0e-4
lr_critic: 3.0e-4
weight_decay: 1.0e-4
batch_size: 256
gamma: 0.99
tau: 0.005
sigma_init: 0.1
sigma_end: 0.1
annealing_num_steps: 1000
init_random_frames: 1000
frames_per_batch: 200
utd_ratio: 1.0
buffer_size: 1000000
