"""The public API for writing a controller (docs/adding-a-controller.md).

A controller is a frozen dataclass subclass of :class:`Composite` (a slow law with the
slow-model choice, the fast parts, saturation and the zero-order hold) whose fields are its
study-file keys, with a compiled law::

    from dataclasses import dataclass
    from srfm_cli.api import Composite, law

    @law
    def my_law(t, q, qd, z, M, Minv, Cp, a, J, Mr, Cpr, ar, e, ed, pdd, prm, tau, dz, work):
        ...
        return True

    @dataclass(frozen=True)
    class MyLaw(Composite):
        kp: float = 100.0
        law = my_law

and a study names it as ``kind = "my_law.py:MyLaw"``. The law's arguments are documented in
:mod:`srfm_cli.controllers.api`.
"""

from .controllers.api import LAW_ARGUMENTS, LAW_SIGNATURE, Law, law
from .controllers.base import Controller, Design
from .controllers.composite import Composite
from .controllers.laws import LAW_SCRATCH
from .errors import ParameterError

__all__ = ["LAW_ARGUMENTS", "LAW_SCRATCH", "LAW_SIGNATURE", "Composite", "Controller", "Design", "Law",
           "ParameterError", "law"]
