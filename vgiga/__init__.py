"""Variational GIGA model core: networks, losses, training, checkpoints, inference.

Importing this package is cheap (no torch); the submodules that need torch import it.
"""

__version__ = "0.1.0"
