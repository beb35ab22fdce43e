"""Data sets: the simulated 2-D world of thesis chapter 7 (:mod:`pft.datasets.world2d`).

The 3-D tabletop world at WAM scale (:mod:`pft.datasets.world3d`, with its
hand paths in :mod:`pft.datasets.handpath`) has motion names of its own and
is imported by its full module path.

Loaders for recorded files and public data sets live in their own modules
(e.g. ``pft.datasets.lasa``) and are imported by their full module path.
"""

from .world2d import (MOTIONS, NAMES, Environment, Variability, demonstrate, generate, move_along,
                      random_environment, render, static_environment)

__all__ = ["MOTIONS", "NAMES", "Environment", "Variability", "demonstrate", "generate", "move_along",
           "random_environment", "render", "static_environment"]
