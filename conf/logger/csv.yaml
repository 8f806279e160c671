# TorchRL CSVLogger: one CSV per metric under <run folder>/<exp_name>/scalars/.
backend: csv
exp_name: ramco
