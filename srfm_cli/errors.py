"""Typed exceptions of srfm. The library raises these; only the CLI prints or exits."""


class SrfmError(Exception):
    """Base of every error srfm raises on purpose."""


class ParameterError(SrfmError, ValueError):
    """A physical or numerical parameter is out of its valid range."""


class KinematicsError(SrfmError, ValueError):
    """A task-space point cannot be reached or the arm is singular."""


class StudyError(SrfmError, ValueError):
    """A study file is unreadable, malformed or inconsistent."""


class SimulationError(SrfmError, RuntimeError):
    """A simulation could not be set up."""


class StoreError(SrfmError, RuntimeError):
    """The results store is missing, unreadable or inconsistent."""


class OutputError(SrfmError, RuntimeError):
    """A file of a report, a figure or an animation cannot be written (a full disk, a read-only
    folder)."""
