"""The vectorised wrapper of lambdified NumPy code (no SymPy here: the warm path of
:mod:`idapbc.sim.exported` calls stored generated code with it, as :func:`idapbc.core.lambdify.numpy_function`
calls freshly lambdified code)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from idapbc.errors import DimensionError, ExpressionTypeError


def _real(value) -> np.ndarray:
    """Float array of ``value``; a non-zero imaginary part (log or sqrt of a negative number)
    becomes NaN, so that it is caught as a non-finite value instead of silently dropped."""
    arr = np.asarray(value)
    if np.iscomplexobj(arr):
        with np.errstate(all="ignore"):
            return np.where(np.abs(arr.imag) <= 1e-14 * np.maximum(1.0, np.abs(arr.real)), arr.real, np.nan)
    try:
        return np.asarray(arr, dtype=float)
    except (TypeError, ValueError):
        raise ExpressionTypeError(f"a compiled expression returned a non-numeric value {value!r}") from None


def numpy_call(fn, shape, nonempty, sizes) -> Callable[..., np.ndarray]:
    """The vectorised wrapper of :func:`numpy_function` around a lambdified ``fn`` (also used for
    the generated code stored in the artefact cache, :mod:`idapbc.sim.exported`)."""

    def call(*arrays):
        if len(arrays) != len(sizes):
            raise TypeError(f"expected {len(sizes)} argument arrays, got {len(arrays)}")
        cols, batch = [], []
        for arr, size in zip(arrays, sizes):
            arr = np.asarray(arr, dtype=float)
            if arr.ndim == 0 or arr.shape[-1] != size:
                raise DimensionError(f"argument of shape {arr.shape} where a last axis of {size} is expected")
            batch.append(arr.shape[:-1])
            cols.extend(np.moveaxis(arr, -1, 0))
        with np.errstate(all="ignore"):
            out = fn(*cols)
        bshape = np.broadcast_shapes(*batch) if batch else ()
        if not nonempty:  # empty matrix (e.g. G_perp of a fully actuated system)
            return np.zeros(bshape + shape)
        out = [np.broadcast_to(_real(o), bshape) for o in out]
        stacked = np.stack(out, axis=-1)
        return stacked.reshape(stacked.shape[:-1] + shape) if shape else stacked[..., 0]

    return call
