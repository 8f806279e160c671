import os

# BLAS threads fight torch's own threads (and pycma's numpy) on small machines.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("MUJOCO_GL", "disable")

import torch  # noqa: E402

# The suite is many small networks: two intra-op threads mostly add contention on a 2-core CI box.
torch.set_num_threads(1)
