# Uniformly random warm-up policy (RandomWarmup); it has no policy, so the planner starts from the
# box centre (Eq. 12 does not apply) and is not updated.
name: random
frames_per_batch: 1000
