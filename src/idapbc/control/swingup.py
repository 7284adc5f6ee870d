"""Energy-based swing-up of the Pendubot under a torque bound (Fantoni & Lozano 2002).

The plant is a two-link arm actuated at the first joint (G = [1, 0]^T) whose inertia matrix
depends on q2 only (:func:`idapbc.model.systems.pendubot.pendubot`; q = 0 upright).  In
velocities it reads ``M(q) qdd + h(q, qd) = [u, 0]^T`` with ``h = C(q, qd) qd + grad V``
(Euler-Lagrange, derived from M and V here, never typed).  Every formula below is a SymPy
expression of :class:`EnergySwingUp`; :meth:`EnergySwingUp.verify` proves the identities.

* **Energy.**  ``E = 1/2 qd^T M qd + V`` and, along the plant, ``dE/dt = qd1 u`` (passivity of
  the actuated joint; Spong 1995, Fantoni & Lozano 2002 ch. 5).  The target is the upright's
  energy ``E* = V(0)``; ``Et = E - E*``.
* **Collocated partial feedback linearisation** (Spong 1995).  The second row gives
  ``qdd2 = -(M21 qdd1 + h2) / M22`` and the first ``u = mbar qdd1 + hbar`` with
  ``mbar = M11 - M12^2 / M22 = det M / M22 > 0`` and ``hbar = h1 - M12 h2 / M22``.
* **Energy, PD and damping in one storage** (Fantoni & Lozano 2002, ch. 5, the Pendubot's energy
  controller; Fantoni, Lozano & Spong, IEEE TAC 45(4), 2000):

      W = kE Phi(Et) + 1/2 kD qd1^2 + 1/2 kP q1^2,
      dW/dt = qd1 (kE phi(Et) u + kD qdd1 + kP q1),     phi = Phi'.

  The commanded acceleration is the PFL's PD with the pumping term,
  ``kD qdd1 = -kP q1 - kV qd1 - kE phi(Et) u``; with ``qdd1 = (u - hbar) / mbar`` this is linear
  in u and gives

      u* = (kD hbar / mbar - kP q1 - kV qd1) / a,   a = kE phi(Et) + kD / mbar,
      dW/dt = -kV qd1^2 <= 0.

  ``Phi(Et) = eps^2 log cosh(Et / eps)``, so ``phi(Et) = eps tanh(Et / eps)``: for ``|Et| << eps``
  ``Phi = Et^2 / 2`` and the pumping term is the classical ``kE (E - E*)`` of Fantoni & Lozano;
  far from the target it saturates at ``kE eps``, so ``a >= kD / mbar_max - kE eps > 0`` whenever
  ``kD > kE eps mbar_max`` (checked on construction), without the classical law's bound
  ``kD > kE |Et|_max mbar_max``, which forces a weak pumping gain near E*.
* **The torque bound in the law.**  Write ``u0 = (kD hbar / mbar - kP q1) / a`` (the torque with
  ``dW/dt = 0``) and ``u = u0 - lam (kV / a) qd1``: then ``dW/dt = -lam kV qd1^2`` exactly, for
  every lam.  The law takes the admissible torque (``|u| <= u_max``) nearest to u*; that is
  ``u = s u*`` with ``s = min(1, u_max / |u*|)`` in (0, 1], so

  - ``dE/dt = qd1 u = s qd1 u*``: the bound scales the energy flow by s > 0 and never reverses
    its sign;
  - ``dW/dt = -lam kV qd1^2`` with ``lam >= 0`` (the storage still decreases) whenever some
    admissible torque keeps ``dW/dt <= 0``, i.e. unless ``|u0| > u_max`` and ``qd1 u0 < 0``; in that
    case no admissible torque can, and this u is the one that minimises ``dW/dt``.  The law
    reports lam for every call.
* **Sampled data.**  The benchmark holds u over each 2 ms step.  The hold delays the law by half
  a step on average, and W drifts upwards near the target (measured on the benchmark
  model with the classical law: ``W + int kV qd1^2`` grew by 0.13 over 18 s at dt = 2 ms and by
  1e-3 at dt = 0.5 ms, and Et drifted from 2e-3 J back to -0.39 J).  With ``predict`` set to the
  hold time, the law is evaluated at the model's state half a hold ahead,
  ``x + (dt/2) f(x, u_prev)`` (a midpoint rule): the held torque then matches the continuous
  law's mean over the hold to O(dt^2) instead of O(dt).

q1 enters W and the PD wrapped into [-pi, pi): W stays continuous (q1^2 takes the same value at
+-pi) and the identities hold on either side; the start hanging down (q1 = -pi, qd = 0) is not an
equilibrium of the law, since the PD term pushes it off.

On ``dW/dt = 0`` (qd1 = 0, hence q1 constant, Et constant) LaSalle's argument of Fantoni & Lozano
gives the homoclinic orbit of the second link (Et = 0, q1 = 0, qd1 = 0), which approaches the
upright; the gains conditions of that argument are not re-derived here, and the swing-up is
only an approach: the catch is the IDA-PBC controller of :mod:`idapbc.control.supervisor`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import sympy as sp

from idapbc.core.symbolic import Matrix
from idapbc.errors import DesignError, ParameterError
from idapbc.model.systems.mechanical import MechanicalSystem

#: Points of the q2 grid on which mbar's maximum is taken (mbar depends on q2 only).
MBAR_GRID = 3601


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class SwingUpGains:
    """Gains of :class:`EnergySwingUp` (module docstring): the pumping gain ``k_energy`` (kE) with
    its saturation scale ``energy_scale`` (eps, J), ``k_d`` (kD), ``k_p`` (kP), ``k_v`` (kV) and
    the torque bound ``u_max`` (N m)."""

    k_energy: float
    energy_scale: float
    k_d: float
    k_p: float
    k_v: float
    u_max: float = 6.0

    def __post_init__(self):
        for name in ("k_energy", "energy_scale", "k_d", "k_p", "k_v", "u_max"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ParameterError(f"swing-up gain {name} must be a positive finite number, got {v!r}")


#: Gains for the RealAIGym Pendubot (design C.1 model 1.0, 6 N m): the best of a random search on
#: the nominal v2 benchmark followed by a local search, so tuned to that one run; the outcome is
#: sensitive to them (docs/realaigym.md gives the numbers).
REALAIGYM_GAINS = SwingUpGains(k_energy=47.912285448140295, energy_scale=0.18453502766592217,
                               k_d=0.7330542282132394, k_p=3.842230261723624, k_v=4.268595482990067)


class EnergySwingUp:
    """The bounded energy swing-up law (module docstring) for a Pendubot-class ``system``.

    ``law(q, qd)`` returns ``(u, info)``; calling the object, ``swing(q, qd)``, returns u with the
    midpoint prediction of ``predict`` seconds (None: none) using the previous output.  q and qd
    are in the model's convention (q = 0 upright); q1 is wrapped into [-pi, pi) for the PD term.
    """

    def __init__(self, system: MechanicalSystem, gains: SwingUpGains, *, predict: float | None = None,
                 values: dict | None = None):
        if not isinstance(system, MechanicalSystem):
            raise ParameterError(f"swing-up: system must be a MechanicalSystem, got {type(system).__name__}")
        if not isinstance(gains, SwingUpGains):
            raise ParameterError(f"swing-up: gains must be SwingUpGains, got {type(gains).__name__}")
        if predict is not None and not (isinstance(predict, (int, float)) and math.isfinite(predict) and predict > 0):
            raise ParameterError(f"swing-up: predict must be a positive hold time in s or None, got {predict!r}")
        if system.n != 2 or system.G != sp.Matrix([1, 0]) or system.M.has(system.q[0]):
            raise DesignError("the energy swing-up needs two links actuated at the first joint (G = [1, 0]^T) "
                              "with M depending on q2 only (the Pendubot)")
        self.system, self.gains, self.predict = system, gains, predict
        self.values = system.nominal_subs(values)
        self._u_prev = 0.0
        self._check_denominator()

    # ------------------------------------------------------------------ symbols and formulas
    @cached_property
    def qd(self) -> tuple:
        return tuple(sp.Symbol(f"dq{i + 1}", real=True) for i in range(2))

    @cached_property
    def u(self) -> sp.Symbol:
        return sp.Symbol("u", real=True)

    @cached_property
    def h(self) -> Matrix:
        """``C(q, qd) qd + grad V`` from the Euler-Lagrange equations of ``1/2 qd^T M qd - V``."""
        s, qd = self.system, sp.Matrix(self.qd)
        T = (qd.T * s.M * qd)[0, 0] / 2
        rows = []
        for i, qi in enumerate(s.q):
            # d/dt (dT/dqd_i) = sum_jk dM_ij/dq_k qd_j qd_k (+ M qdd, moved to the left-hand side)
            dd = sum(sp.diff(s.M[i, j], qk) * qd[j] * qd[k] for j in range(2) for k, qk in enumerate(s.q))
            rows.append(dd - sp.diff(T, qi) + sp.diff(s.V, qi))
        return Matrix(rows)

    @cached_property
    def qdd(self) -> Matrix:
        """The plant's accelerations ``M^-1 ([u, 0]^T - h)``."""
        M = self.system.M
        rhs = sp.Matrix([self.u, 0]) - sp.Matrix(self.h)
        det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
        adj = sp.Matrix([[M[1, 1], -M[0, 1]], [-M[1, 0], M[0, 0]]])
        return Matrix(adj * rhs / det)

    @cached_property
    def energy(self) -> sp.Expr:
        qd = sp.Matrix(self.qd)
        return (qd.T * self.system.M * qd)[0, 0] / 2 + self.system.V

    @cached_property
    def energy_target(self) -> sp.Expr:
        """E* = V(q = 0), the upright's energy."""
        return self.system.V.subs(dict.fromkeys(self.system.q, 0))

    @cached_property
    def mbar(self) -> sp.Expr:
        M = self.system.M
        return M[0, 0] - M[0, 1] ** 2 / M[1, 1]

    @cached_property
    def hbar(self) -> sp.Expr:
        M, h = self.system.M, self.h
        return h[0] - M[0, 1] * h[1] / M[1, 1]

    def storage(self) -> sp.Expr:
        """W = kE eps^2 log cosh(Et / eps) + 1/2 kD qd1^2 + 1/2 kP q1^2 (gains as symbols)."""
        kE, kD, kP, eps = sp.symbols("k_E k_D k_P epsilon", positive=True)
        Et = self.energy - self.energy_target
        return kE * eps ** 2 * sp.log(sp.cosh(Et / eps)) + kD * self.qd[0] ** 2 / 2 + kP * self.system.q[0] ** 2 / 2

    def law_expressions(self, phi=None) -> dict:
        """``a``, ``u0`` and ``u*`` with gains as symbols; ``phi`` the value of the pumping function
        (default eps tanh(Et / eps); a free symbol proves the identities for any Phi)."""
        kE, kD, kP, kV, eps = sp.symbols("k_E k_D k_P k_V epsilon", positive=True)
        Et = self.energy - self.energy_target
        ph = eps * sp.tanh(Et / eps) if phi is None else phi
        a = kE * ph + kD / self.mbar
        u0 = (kD * self.hbar / self.mbar - kP * self.system.q[0]) / a
        return {"a": a, "u0": u0, "u_star": u0 - kV * self.qd[0] / a, "phi": ph}

    def time_derivative(self, expr, u) -> sp.Expr:
        """d expr / dt along the plant with input ``u``."""
        q, qd = self.system.q, self.qd
        qdd = self.qdd.subs(self.u, u)
        return sum(sp.diff(expr, q[i]) * qd[i] + sp.diff(expr, qd[i]) * qdd[i] for i in range(2))

    def storage_rate(self, u, phi) -> sp.Expr:
        """dW/dt along the plant for W = kE Phi(Et) + 1/2 kD qd1^2 + 1/2 kP q1^2 with phi = Phi'(Et)
        (chain rule on the first term; dE/dt itself is the plant's, not qd1 u)."""
        kE, kD, kP = sp.symbols("k_E k_D k_P", positive=True)
        q1, d1 = self.system.q[0], self.qd[0]
        return (kE * phi * self.time_derivative(self.energy, u) + kD * d1 * self.qdd.subs(self.u, u)[0]
                + kP * q1 * d1)

    def verify(self) -> dict:
        """Symbolic proofs that residuals vanish identically (parameters c1..c5, g and the gains as
        symbols; :func:`idapbc.core.zerotest.simplify_residual`): ``{name: ZeroTest}``.

        * ``energy_rate``: dE/dt - qd1 u along the plant;
        * ``pfl``: u - (mbar qdd1 + hbar) (the collocated linearisation);
        * ``storage_rate``: dW/dt + kV qd1^2 under u*, phi a free symbol (any pumping function);
        * ``bounded_storage_rate``: dW/dt + lam kV qd1^2 under u0 - lam (kV / a) qd1, any lam;
        * ``phi_is_derivative``: d/dEt [eps^2 log cosh(Et / eps)] - eps tanh(Et / eps), so that
          :meth:`storage` is the W of :meth:`storage_rate` with phi = eps tanh(Et / eps).
        """
        from idapbc.core.zerotest import ZeroTest, simplify_residual

        q, u = self.system.q, self.u
        coords = (*q, *self.qd)
        phi, lam = sp.Symbol("phi", real=True), sp.Symbol("lambda", real=True)
        kV = sp.Symbol("k_V", positive=True)
        law = self.law_expressions(phi)
        d1 = self.qd[0]
        checks = {
            "energy_rate": self.time_derivative(self.energy, u) - d1 * u,
            "pfl": u - (self.mbar * self.qdd[0] + self.hbar),
            "storage_rate": self.storage_rate(law["u_star"], phi) + kV * d1 ** 2,
            "bounded_storage_rate": self.storage_rate(law["u0"] - lam * kV * d1 / law["a"], phi)
            + lam * kV * d1 ** 2,
        }
        out = {name: simplify_residual(r, coords) for name, r in checks.items()}
        # hyperbolic functions are outside simplify_residual's trigonometric reduction; this one is small
        e, eps = sp.Symbol("e", real=True), sp.Symbol("epsilon", positive=True)
        r = sp.simplify((sp.diff(eps ** 2 * sp.log(sp.cosh(e / eps)), e) - eps * sp.tanh(e / eps)).rewrite(sp.exp))
        out["phi_is_derivative"] = ZeroTest(r == 0, False, r)
        return out

    # ------------------------------------------------------------------ numbers
    @cached_property
    def _fns(self):
        """Lambdified (mbar, hbar, E - E*) and the plant's accelerations, parameters at ``values``."""
        q, qd, v = self.system.q, self.qd, self.values
        args = (*q, *qd)
        terms = [e.subs(v) for e in (self.mbar, self.hbar, self.energy - self.energy_target)]
        acc = [e.subs(v) for e in self.qdd]
        return (sp.lambdify(args, terms, "math", cse=True), sp.lambdify((*args, self.u), acc, "math", cse=True))

    @cached_property
    def mbar_max(self) -> float:
        """max over q2 of mbar (on a grid of MBAR_GRID points over one period, plus 1 %)."""
        f = sp.lambdify(self.system.q[1], self.mbar.subs(self.values), "numpy")
        grid = np.linspace(-math.pi, math.pi, MBAR_GRID)
        return 1.01 * float(np.max(np.broadcast_to(f(grid), grid.shape)))

    def _check_denominator(self) -> None:
        g = self.gains
        if not g.k_d > g.k_energy * g.energy_scale * self.mbar_max:
            raise ParameterError(f"swing-up gains: k_d must exceed k_energy * energy_scale * max mbar = "
                                 f"{g.k_energy * g.energy_scale * self.mbar_max:.4g} (so that a > 0), got {g.k_d:g}")

    def energy_error(self, q, qd) -> float:
        """E - E* at (q, qd)."""
        return float(self._fns[0](q[0], q[1], qd[0], qd[1])[2])

    def accelerations(self, q, qd, u: float) -> tuple[float, float]:
        a1, a2 = self._fns[1](q[0], q[1], qd[0], qd[1], u)
        return float(a1), float(a2)

    def law(self, q, qd) -> tuple[float, dict]:
        """The bounded law at (q, qd): ``(u, {"u_star", "u0", "lam", "scale", "energy_error", "decreasing"})``.

        ``scale`` = s = u / u*; ``lam`` is the damping scale with dW/dt = -lam kV qd1^2 (None when
        qd1 = 0, where dW/dt = 0); ``decreasing``: whether dW/dt <= 0 holds with this u.
        """
        g = self.gains
        q1, q2 = _wrap(float(q[0])), float(q[1])
        d1, d2 = float(qd[0]), float(qd[1])
        mb, hb, Et = self._fns[0](q1, q2, d1, d2)
        a = g.k_energy * g.energy_scale * math.tanh(Et / g.energy_scale) + g.k_d / mb
        u0 = (g.k_d * hb / mb - g.k_p * q1) / a
        u_star = u0 - g.k_v * d1 / a
        s = 1.0 if abs(u_star) <= g.u_max else g.u_max / abs(u_star)
        u = s * u_star
        lam = None if d1 == 0 else a * (u0 - u) / (g.k_v * d1)
        return u, {"u_star": u_star, "u0": u0, "lam": lam, "scale": s, "energy_error": Et,
                   "decreasing": lam is None or lam >= 0}

    def reset(self) -> None:
        self._u_prev = 0.0

    def __call__(self, q, qd) -> float:
        if self.predict is not None:
            # midpoint of the hold interval under the previous output (module docstring)
            h = 0.5 * self.predict
            a1, a2 = self.accelerations(q, qd, self._u_prev)
            q = (q[0] + h * qd[0], q[1] + h * qd[1])
            qd = (qd[0] + h * a1, qd[1] + h * a2)
        u, _ = self.law(q, qd)
        self._u_prev = u
        return u

