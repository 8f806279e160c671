from torchrl_ramco.objectives.risk import (
    RISK_MEASURES,
    cvar_factor,
    empirical_cvar,
    gaussian_cvar,
    get_risk_measure,
    mean,
    mean_std,
    worst_case,
)
from torchrl_ramco.objectives.world_model_loss import DropoutWorldModelLoss

__all__ = [
    "DropoutWorldModelLoss",
    "RISK_MEASURES",
    "cvar_factor",
    "empirical_cvar",
    "gaussian_cvar",
    "get_risk_measure",
    "mean",
    "mean_std",
    "worst_case",
]
