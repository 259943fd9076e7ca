"""The robot model: mode shapes, kinematics, dynamics, impact and the slow/fast split."""

from . import loading  # noqa: F401  (first: numba's import and srfm's load path, see loading)
