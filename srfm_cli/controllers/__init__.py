"""Controllers: one module per kind behind :class:`~srfm_cli.controllers.base.Controller`."""

from . import nmpc_lqr, none, pd, smc_lqr  # noqa: F401  (registration)
from .base import REGISTRY, Controller, Design, make_controller

__all__ = ["REGISTRY", "Controller", "Design", "make_controller"]
