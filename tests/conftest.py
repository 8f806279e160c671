import os

# BLAS threads fight torch's own threads (and pycma's numpy) on small machines.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("MUJOCO_GL", "disable")

import torch  # noqa: E402

# The suite is many small networks: two intra-op threads mostly add contention on a 2-core CI box.
torch.set_num_threads(1)


def pytest_collection_modifyitems(config, items):
    """Tests of an ``xdist_group`` first: each group is one worker's block (``--dist
    loadgroup``), so a long one started last leaves the other worker idle at the end."""
    grouped = [item for item in items if item.get_closest_marker("xdist_group")]
    if grouped:
        items[:] = grouped + [item for item in items if item not in grouped]
