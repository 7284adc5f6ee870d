"""The explicit Runge-Kutta methods the C engine implements, as data.

The C engine owns its algorithm: the step loop, the error norm, the step-size control and the
dense output are written in ``_c/erk.c`` (and ``_c/erk_simd.c``), and the coefficients and
step-control constants are this module's.  They are the same numbers diffrax uses
(``diffrax.Tsit5.tableau``, ``diffrax.Dopri5.tableau``, ``diffrax.PIDController``'s defaults:
public attributes), so that the C engine takes the same steps as ``diffeqsolve`` (the JAX
engine) to rounding; ``tests/test_butcher.py`` checks them against diffrax's public tableaux and
step-control defaults and, for Dormand-Prince, against the exact rationals of Dormand & Prince
(1980).

* Tsit5: Tsitouras, "Runge-Kutta pairs of order 5(4) satisfying only the first column
  simplifying assumption", Comput. Math. Appl. 62 (2011), Table 1, with its continuous extension
  (the b_i(theta) polynomials of :func:`tsit5_weights`).
* Dopri5: Dormand & Prince, J. Comput. Appl. Math. 6 (1980), with Shampine's 4th-order dense
  output at the midpoint (``c_mid``; Hairer, Norsett & Wanner, Solving ODEs I, §II.6).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Tableau:
    name: str
    a: np.ndarray  # (6, 7) stage coefficients, row i builds the input of stage i + 1
    b_error: np.ndarray  # (7,) b - b_hat: the embedded error estimate
    error_order: float  # the order used in the step-size exponent
    c_mid: np.ndarray | None  # dopri5 dense output; None for tsit5's own interpolant


_TSIT5_A = [
    [0.161],
    [-0.008480655492356989, 0.335480655492357],
    [2.8971530571054935, -6.359448489975075, 4.3622954328695815],
    [5.325864828439257, -11.748883564062828, 7.4955393428898365, -0.09249506636175525],
    [5.86145544294642, -12.92096931784711, 8.159367898576159, -0.071584973281401, -0.028269050394068383],
    [0.09646076681806523, 0.01, 0.4798896504144996, 1.379008574103742, -3.290069515436081, 2.324710524099774],
]
_TSIT5_E = [0.0017800110522257773, 0.0008164344596567463, -0.007880878010261994, 0.1447110071732629,
            -0.5823571654525552, 0.45808210592918686, -0.015151515151515152]

_DOPRI5_A = [
    [0.2],
    [0.075, 0.225],
    [0.9777777777777777, -3.7333333333333334, 3.5555555555555554],
    [2.9525986892242035, -11.595793324188385, 9.822892851699436, -0.2908093278463649],
    [2.8462752525252526, -10.757575757575758, 8.906422717743473, 0.2784090909090909, -0.2735313036020583],
    [0.09114583333333333, 0.0, 0.44923629829290207, 0.6510416666666666, -0.322376179245283, 0.13095238095238096],
]
_DOPRI5_E = [0.0008217592592592582, 0.0, -0.002835180193670739, 0.024652777777777746, -0.03390919811320753,
             0.02793650793650794, -0.016666666666666666]
_DOPRI5_CMID = [0.10013431883002395, 0.0, 0.3918321794184259, -0.02982460176594817, 0.05893268337240795,
                -0.04497888809104361, 0.023904308236133973]

#: The exact Dormand-Prince coefficients (row-major a, then b, then b_hat), for the tests.
DOPRI5_EXACT = {
    "a": [["1/5"], ["3/40", "9/40"], ["44/45", "-56/15", "32/9"],
          ["19372/6561", "-25360/2187", "64448/6561", "-212/729"],
          ["9017/3168", "-355/33", "46732/5247", "49/176", "-5103/18656"],
          ["35/384", "0", "500/1113", "125/192", "-2187/6784", "11/84"]],
    "b": ["35/384", "0", "500/1113", "125/192", "-2187/6784", "11/84", "0"],
    # diffrax's embedded solution (its error estimate is 2/3 of the one from Dormand & Prince's printed
    # b_hat = 5179/57600, 0, 7571/16695, 393/640, -92097/339200, 187/2100, 1/40): the engines follow it
    "b_hat": ["1951/21600", "0", "22642/50085", "451/720", "-12231/42400", "649/6300", "1/60"],
}


#: Step-size control of the C integrators: diffrax's ``PIDController`` defaults (pure integral control,
#: pcoeff = dcoeff = 0, with the RMS norm), as data; ``tests/test_butcher.py`` checks them against
#: diffrax's public class.
STEP_CONTROL = {"safety": 0.9, "factormin": 0.2, "factormax": 10.0, "icoeff": 1.0}


def _square(rows) -> np.ndarray:
    a = np.zeros((6, 7))
    for i, row in enumerate(rows):
        a[i, :len(row)] = row
    return a


def tableau(name: str) -> Tableau:
    """The tableau of ``tsit5`` or ``dopri5``."""
    if name == "tsit5":
        return Tableau("tsit5", _square(_TSIT5_A), np.asarray(_TSIT5_E), 5.0, None)
    if name == "dopri5":
        return Tableau("dopri5", _square(_DOPRI5_A), np.asarray(_DOPRI5_E), 5.0, np.asarray(_DOPRI5_CMID))
    raise ValueError(f"no tableau for {name!r}; tsit5 or dopri5")


def tsit5_weights(t, xp=np):
    """Weights ``b_1(t) .. b_7(t)`` (stacked on a new first axis) of Tsitouras' continuous
    extension at ``t`` in [0, 1]: ``y(t0 + t h) = y0 + sum_i b_i(t) k_i`` with ``k_i = h f_i``.
    ``xp``: the array module (NumPy, or ``jax.numpy`` inside a traced program)."""
    b1 = -1.0530884977290216 * t * (t - 1.3299890189751412) * (t ** 2 - 1.4364028541716351 * t + 0.7139816917074209)
    b2 = 0.1017 * t ** 2 * (t ** 2 - 2.1966568338249754 * t + 1.2949852507374631)
    b3 = 2.490627285651252793 * t ** 2 * (t ** 2 - 2.38535645472061657 * t + 1.57803468208092486)
    b4 = -16.54810288924490272 * (t - 1.21712927295533244) * (t - 0.61620406037800089) * t ** 2
    b5 = 47.37952196281928122 * (t - 1.203071208372362603) * (t - 0.658047292653547382) * t ** 2
    b6 = -34.87065786149660974 * (t - 1.2) * (t - 0.666666666666666667) * t ** 2
    b7 = 2.5 * (t - 1) * (t - 0.6) * t ** 2
    return xp.stack([b1, b2, b3, b4, b5, b6, b7])


#: diffeqsolve ends a step exactly on t1 when it would end within this many ULP before t1
#: (its step loop clips there, to avoid a vanishing last interval for the dense output).
CLIP_ULPS = 100


def clip_to_end(tprev, tnext, t1, floor, keep, xp=np):
    """The next step's end: ``t1`` when ``tnext`` passes ``floor`` (``CLIP_ULPS`` before t1) and the
    step was kept, else halfway to ``t1`` (a rejected step that would pass the floor)."""
    clip = tnext > floor
    tclip = xp.where(keep, t1, tprev + 0.5 * (t1 - tprev))
    return xp.where(clip, tclip, tnext)


def prev_float(x, xp=np):
    """The floating-point number just below ``x`` (``-tiny`` for 0)."""
    return xp.where(x == 0, -xp.finfo(x.dtype).tiny, xp.nextafter(x, -xp.inf))
