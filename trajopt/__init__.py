"""trajopt: convex and nonconvex trajectory optimization of rigid-body bearing formations on SE(3).

Reference implementation of "Convex Optimization of Bearing Formation Control of Rigid bodies on
Lie Group" (Mansourinasab, Sojoodi, Moghadasi). See ``docs/formulation.md`` for every model solved.
"""

__version__ = "0.1.0"
