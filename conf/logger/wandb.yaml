# TorchRL WandbLogger; offline by default (no network). `wandb sync <run folder>/wandb/...` uploads.
# `offline` is TorchRL's own switch (it sets WANDB_MODE before wandb.init and skips the login);
# other keys go to wandb.init unchanged.
backend: wandb
exp_name: ramco
project: torchrl_ramco
offline: true
