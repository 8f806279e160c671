# TorchRL WandbLogger; offline by default (no network). `wandb sync <run folder>/wandb/...` uploads.
backend: wandb
exp_name: ramco
project: torchrl_ramco
offline: true
mode: offline
