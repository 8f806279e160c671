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
    "GaussianCVaR",
    "Mean",
    "MeanStd",
    "RISK_MEASURES",
    "RiskMeasure",
    "WorstCase",
    "cvar_factor",
    "make_risk_measure",
]
