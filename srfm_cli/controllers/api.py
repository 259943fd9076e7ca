"""The public API of a control law (docs/adding-a-controller.md): its signature, the decorator
that compiles it, and the handle the compiled loop calls it by.

A law is a Python function of the 19 arguments of :data:`LAW_ARGUMENTS`, compiled by numba on its
own (``@law``) with :data:`LAW_SIGNATURE` and cached on disk. The framework and the integrators
take it as a first-class function (``numba.types.FunctionType``) argument: they are compiled once
for every law, and a new or edited law compiles alone, in about a second.

    t       float        time [s]
    q, qd   [n]          generalized coordinates and rates (n = 5 + 2N: the rigid five, then
                         the modal coordinates of link 1 and link 2)
    z       [m]          the law's own states (m = the class's ``law_states``; start at zero)
    M       [5 x 5]      task-space inertia of the slow model: tau = M p_s'' + C p_s'
    Minv    [5 x 5]      M^-1 (only when the class sets ``inverse_model = True``; NaN otherwise)
    Cp      [5]          C p_s' of the slow model
    a       [5]          M^-1 C p_s'
    J       [5 x 5]      task Jacobian J_R: p_s' = J_R q_R' (p_s = [xb, yb, theta0, xe, ye] of
                         the rigid coordinates q_R = q[:5])
    Mr, Cpr, ar          the rigid nominal model's M, C p_s', M^-1 C p_s' (with
                         ``slow_model = "rigid"`` the same as M, Cp, a; for the coupled model
                         only when the class sets ``rigid_model = True``; NaN otherwise)
    e, ed   [5]          p_s - p_ref, p_s' - p_ref' (p_ref: the desired motion, shifted by the
                         reference-shift fast part when it is on)
    pdd     [5]          p_ref''
    prm     [k]          the law's packed parameters (the class's ``law_parameters``)
    tau     [5] out      the slow input [Fx, Fy, tau_b, tau_1, tau_2] [N, N m]
    dz      [m] out      the rates of the law's states
    work    [6 x 5 x 5]  scratch, contents undefined on entry

It returns True, or False to stop the run (status ``diverged``, "the control law failed"). The
framework adds the fast part's input, saturates, and holds the input (and the rates of the law's
states) under a zero-order hold.
"""

from __future__ import annotations

import inspect

from numba import types
from numba.experimental.function_type import _get_wrapper_address
from numba.extending import typeof_impl

from ..model.jit import njit

_f1 = types.float64[::1]
_f2 = types.float64[:, ::1]
_f3 = types.float64[:, :, ::1]

LAW_ARGUMENTS = ("t", "q", "qd", "z", "M", "Minv", "Cp", "a", "J", "Mr", "Cpr", "ar", "e", "ed", "pdd", "prm",
                 "tau", "dz", "work")
#: bool law(t, q, qd, z, M, Minv, Cp, a, J, Mr, Cpr, ar, e, ed, pdd, prm, tau, dz, work)
LAW_SIGNATURE = types.boolean(types.float64, _f1, _f1, _f1, _f2, _f2, _f1, _f1, _f2, _f2, _f1, _f1, _f1, _f1, _f1,
                              _f1, _f1, _f1, _f3)


class LawError(ValueError):
    """A function that cannot be a law (wrong arguments, or it does not compile as one)."""


class Law:
    """A control law: ``py_func`` compiled with :data:`LAW_SIGNATURE` on first use (and cached on
    disk). Calling it calls the compiled law (from Python: a smoke test, a unit test)."""

    def __init__(self, py_func):
        if isinstance(py_func, Law):
            py_func = py_func.py_func
        py_func = getattr(py_func, "py_func", py_func)  # a numba dispatcher: its Python function
        if not callable(py_func):
            raise LawError(f"expected a function, got {type(py_func).__name__}")
        try:
            params = list(inspect.signature(py_func).parameters.values())
        except (TypeError, ValueError):
            raise LawError("expected a Python function") from None
        if len(params) != len(LAW_ARGUMENTS) or any(p.kind not in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)
                                                    for p in params):
            raise LawError(f"expected a function of the {len(LAW_ARGUMENTS)} arguments ({', '.join(LAW_ARGUMENTS)}), "
                           f"got {len(params)} ({', '.join(p.name for p in params)})")
        self.py_func = py_func
        self.__name__ = py_func.__name__
        self.__doc__ = py_func.__doc__
        self._dispatcher = None
        self._handle = None

    @property
    def dispatcher(self):
        """The compiled law (compiled, or loaded from the cache, on first use)."""
        if self._dispatcher is None:
            try:  # without numba's reference counting (as the hot path is: see jit.njit_noref) ...
                self._dispatcher = njit(LAW_SIGNATURE, cache=True, nogil=True, _nrt=False)(self.py_func)
            except Exception:
                try:  # ... unless the law needs it (it allocates arrays)
                    self._dispatcher = njit(LAW_SIGNATURE, cache=True, nogil=True)(self.py_func)
                except Exception as exc:  # numba's typing and lowering errors
                    raise LawError(f"{self.__name__} does not compile as a law of the signature "
                                   f"bool({', '.join(LAW_ARGUMENTS)}): {_reason(exc)}") from None
        return self._dispatcher

    def handle(self) -> LawHandle:
        """What the compiled loop receives: the law as a first-class function."""
        if self._handle is None:
            self.dispatcher  # noqa: B018  (compile first, with the error above)
            self._handle = LawHandle(self)
        return self._handle

    def __call__(self, *args):
        return self.dispatcher(*args)

    def __reduce__(self):  # a law travels as the function it wraps (a worker compiles or loads it)
        return (Law, (self.py_func,))


def _reason(exc: Exception) -> str:
    """numba's compile error in one line: its first line that says what is wrong (not the
    pipeline's headers), and the file and line it points at."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    what = next((line for line in lines if not line.startswith(("Failed in", "During:", "File ", "^", "<source"))
                 and not line.startswith(">>>")), type(exc).__name__)
    where = next((line for line in lines if line.startswith("File ")), "")
    where = where.replace('File "', "").replace('", line ', ":").rstrip(":") if where else ""
    return f"{what}" + (f" ({where})" if where else "")


class LawHandle(types.WrapperAddressProtocol):
    """A compiled law as numba's first-class function type of :data:`LAW_SIGNATURE`: every law has
    this one type, so the compiled callers are compiled once (not once per law)."""

    def __init__(self, law_: Law):
        self.law = law_
        self._address = None

    def __wrapper_address__(self):
        # (asked for on every call of a compiled loop with the law: ~40 us each without the cache)
        if self._address is None:
            self._address = _get_wrapper_address(self.law.dispatcher, LAW_SIGNATURE)
        return self._address

    def signature(self):
        return LAW_SIGNATURE


_LAW_TYPE = types.FunctionType(LAW_SIGNATURE)


@typeof_impl.register(LawHandle)
def _typeof_law(val, c):
    """Every law's numba type, built once (numba's own typeof builds it on every call: ~50 us)."""
    return _LAW_TYPE


def law(py_func) -> Law:
    """Decorator: make ``py_func`` a control law (see the module's docstring for its arguments)."""
    return Law(py_func)


@law
def no_law(t, q, qd, z, M, Minv, Cp, a, J, Mr, Cpr, ar, e, ed, pdd, prm, tau, dz, work):
    """The zero input (what an inactive or law-less segment passes; the framework does not call it)."""
    for i in range(5):
        tau[i] = 0.0
    return True
