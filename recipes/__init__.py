"""The RAMCO recipe's helpers, installed as ``torchrl_ramco_recipes`` (see ``pyproject.toml``).

``python recipes/ramco.py`` is the entry point; it imports its factories (``utils``), their
assembly into a run (``components``), outputs
(``outputs``) and run-folder policy (``folders``) from this installed package, so launchers
that start fresh interpreters (submitit) find them without editing the import path. The library
``torchrl_ramco`` never imports this package (nor Hydra).
"""
