# @package _global_
# MBMF on 2 CPU cores (conf/algo/mbmf.yaml has the paper's values, quoted here):
trainer:
  warmup_frames: 500       # 20000 random steps
world_model:
  fit:
    epochs: 20             # Nagabandi et al.: 60
