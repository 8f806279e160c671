"""The results format every loop writes and every figure reads: rows, summary, episode log.

``episodes.csv`` holds one :func:`~torchrl_ramco.results.rows.episode_row` per real episode,
``results.json`` the :func:`~torchrl_ramco.results.summary.results_summary` of them; an
:class:`~torchrl_ramco.results.episode_log.EpisodeLog` reads the rows off a loop's real data,
whose layout (transition keys, padded rollouts) is :mod:`~torchrl_ramco.results.transitions`.
"""

from torchrl_ramco.results.episode_log import EpisodeLog
from torchrl_ramco.results.rows import (
    EPISODE_COLUMNS,
    PHASES,
    TRAINING_PHASES,
    episode_row,
    read_episodes_csv,
    write_episodes_csv,
)
from torchrl_ramco.results.summary import LAST_K, RESULTS_KEYS, phase_returns, results_summary
from torchrl_ramco.results.transitions import TRANSITION_KEYS, VALID_KEY, valid_steps

__all__ = [
    "EPISODE_COLUMNS",
    "EpisodeLog",
    "LAST_K",
    "PHASES",
    "RESULTS_KEYS",
    "TRAINING_PHASES",
    "TRANSITION_KEYS",
    "VALID_KEY",
    "episode_row",
    "phase_returns",
    "read_episodes_csv",
    "results_summary",
    "valid_steps",
    "write_episodes_csv",
]
