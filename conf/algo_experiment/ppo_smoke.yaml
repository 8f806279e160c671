# @package _global_
# PPO's part of experiment=smoke (seconds; the shared smoke.yaml sets 20-step episodes): 100 real
# steps in on-policy batches of 40 (2 epochs of minibatches of 20), an evaluation every 50 steps
# and checkpoints at the episode ends after steps 40 and 80 (the last one inside a batch).
total_frames: 100
algo:
  hidden_sizes: [16, 16]
  frames_per_batch: 40
  num_epochs: 2
  minibatch_size: 20
model_free:
  eval_every: 50
  eval_episodes: 2
  checkpoint_every: 40
