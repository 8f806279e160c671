from torchrl_ramco.objectives.ensemble_loss import (
    PETS_WEIGHT_DECAY,
    EnsembleDynamicsModel,
    GaussianEnsembleLoss,
)
from torchrl_ramco.objectives.risk import (
    RISK_MEASURES,
    EmpiricalCVaR,
    GaussianCVaR,
    Mean,
    MeanStd,
    RiskMeasure,
    WorstCase,
    cvar_factor,
    make_risk_measure,
)
from torchrl_ramco.objectives.world_model_loss import DropoutWorldModelLoss

__all__ = [
    "DropoutWorldModelLoss",
    "EmpiricalCVaR",
    "EnsembleDynamicsModel",
    "GaussianCVaR",
    "GaussianEnsembleLoss",
    "Mean",
    "MeanStd",
    "PETS_WEIGHT_DECAY",
    "RISK_MEASURES",
    "RiskMeasure",
    "WorstCase",
    "cvar_factor",
    "make_risk_measure",
]
