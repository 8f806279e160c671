# Any gymnasium env with Box observations and actions (torchrl_ramco.envs.gym.GymTaskEnv):
# python recipes/ramco.py env=gym env.id=Pendulum-v1. `name` selects the class; the other keys are
# GymTaskEnv arguments. A known reward (torchrl_ramco/envs/rewards.py REWARD_FNS) is used by the
# planner; otherwise the world model learns it (world_model.reward_head: null picks this).
name: gym
id: Pendulum-v1
max_steps: null   # null: the id's registered max_episode_steps (200 for Pendulum-v1)
