from torchrl_ramco.warmup.base import WARMUP_AGENTS, WarmupAgent, make_warmup_agent
from torchrl_ramco.warmup.ddpg import DDPGWarmup
from torchrl_ramco.warmup.off_policy import OffPolicyAgent
from torchrl_ramco.warmup.ppo import PPOWarmup
from torchrl_ramco.warmup.random_agent import RandomWarmup
from torchrl_ramco.warmup.sac import SACWarmup

__all__ = [
    "DDPGWarmup",
    "OffPolicyAgent",
    "PPOWarmup",
    "RandomWarmup",
    "SACWarmup",
    "WARMUP_AGENTS",
    "WarmupAgent",
    "make_warmup_agent",
]
