"""Exception hierarchy of idapbc.

Every error the library raises on bad input is an :class:`IDAPBCError` and also a
``ValueError`` or ``TypeError`` (as in python-control), so callers can catch either
our type or the built-in one.  Messages say what is wrong and how to fix it.
"""

from __future__ import annotations

from typing import Any


class IDAPBCError(Exception):
    """Base class of all idapbc errors."""


class ModelError(IDAPBCError, ValueError):
    """The mechanical model is malformed (M not symmetric/positive definite, G rank...)."""


class DimensionError(ModelError):
    """A matrix or vector has the wrong shape."""


class ExpressionTypeError(IDAPBCError, TypeError):
    """An argument has the wrong type (e.g. a string where a SymPy expression is needed)."""


class ParameterError(IDAPBCError, ValueError):
    """Unknown, missing, non-finite or non-physical parameter value."""


class DesignError(IDAPBCError, ValueError):
    """The IDA-PBC design is invalid (Md, Kv, Vd minimum, equilibrium...)."""


class MatchingError(DesignError):
    """A matching equation does not hold.

    Attributes
    ----------
    residual:
        The (simplified) symbolic residual expression.
    worst_state:
        The sampled state where the numerical residual is largest, as a dict.
    worst_value:
        The largest absolute numerical residual found.
    """

    def __init__(self, message: str, *, residual: Any = None, worst_state: dict | None = None,
                 worst_value: float | None = None):
        super().__init__(message)
        self.residual = residual
        self.worst_state = worst_state
        self.worst_value = worst_value


class ParametrisationError(DesignError):
    """The potential energy is not linear in the uncertain parameters (eq. 33)."""


class CertificationError(DesignError):
    """A controller's closed loop is not the port-Hamiltonian system it claims to be."""


class GainError(DesignError):
    """A controller gain breaks a condition of its proposition (Gamma > 0, Psi1 admissible...)."""


class OptionError(IDAPBCError, ValueError):
    """An option of a library call is out of range (``samples=0``, a negative budget...)."""


class BudgetError(IDAPBCError, ValueError):
    """Symbolic work would exceed its size or time budget; the message says which step and what to do."""


class OutputError(IDAPBCError, ValueError):
    """An output file cannot be written (read-only directory, full disk, a device in the way)."""


class SimulationInputError(IDAPBCError, ValueError):
    """Bad arguments to ``simulate`` (non-finite x0, t1 <= t0, samples < 2...)."""


class ModelFileError(IDAPBCError, ValueError):
    """A TOML model file is malformed or unsafe; the message names the line."""


class ParameterFileError(IDAPBCError, ValueError):
    """A parameter file to import (a flat ``key: value`` YAML file) is malformed; the message names the line."""


class SweepError(IDAPBCError, ValueError):
    """Bad sweep specification, or a resume that does not match the stored sweep."""


class CodegenError(IDAPBCError, RuntimeError):
    """Code generation or compilation of a controller failed (e.g. no C compiler, or text that is not a
    number or a checked identifier would reach the generated C)."""


class PrecisionError(IDAPBCError, RuntimeError):
    """64-bit floats are needed but JAX runs with 32-bit floats."""


class CEngineUnsupported(SimulationInputError):
    """The run asks for something the C engine does not implement (use ``engine='jax'``)."""


class CEngineUnavailable(IDAPBCError, RuntimeError):
    """No working C compiler (or the generated code does not compile)."""


class NoClosedForm(DesignError):
    """SymPy found no closed form (or ran past its budget): the numeric path may take over."""


class ExportUnsupported(IDAPBCError, RuntimeError):
    """This run cannot be served by an exported plan (it takes the traced path)."""

    #: whether the reason belongs to the scenario (stored, so later runs skip the attempt) rather
    #: than to this process (host callbacks traced under an earlier Equinox mode: not stored)
    persistent = True


class ReproduceError(IDAPBCError):
    """An experiment of ``reproduce all`` failed; the partial report was written."""


class UntrustedFile(IDAPBCError, OSError):
    """A cache file that is not a regular file owned by this user (or is too long, or sits in a
    directory that other users can write)."""


class FileRefused(IDAPBCError, OSError):
    """:func:`read_regular` refused a file: ``kind`` is ``not_regular``, ``owner`` or ``too_long``
    (``size``: its length, when known)."""

    def __init__(self, kind: str, size: int | None = None):
        super().__init__(kind)
        self.kind, self.size = kind, size


class NumericBudget(IDAPBCError):
    """Internal: :func:`numeric_value` refuses an expression; ``str()`` says why (one line)."""
