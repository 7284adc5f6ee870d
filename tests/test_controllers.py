"""Certification of every controller: closed loop = claimed PCH form; wrong laws are rejected."""

import numpy as np
import pytest
import sympy as sp

from idapbc import CertificationError, GainError, ParametrisationError
from idapbc.control.controllers import IDAPBC, AdaptiveFriction, AdaptivePotential, AdaptivePotentialST, make_controller
from idapbc.control.controllers.parametrisation import linear_parametrisation
from idapbc.core.zerotest import simplify_residual


def test_classical_certifies_symbolically(acrobot_design, disk_design):
    for d in (acrobot_design, disk_design):
        report = IDAPBC(d).certify(symbolic=True)
        assert report.passed
        assert report.checks[0].symbolic == "0 (exact)"


@pytest.mark.parametrize("k1", [0.0, 1.0])
def test_adaptive_friction_certifies(acrobot_design, k1):
    c = AdaptiveFriction(acrobot_design, gamma=1.0, psi1_gain=k1)
    report = c.certify()
    assert report.passed, report.format()
    assert report.checks[0].numeric_worst < 1e-11


def test_adaptive_friction_rejects_flipped_signs(acrobot_design):
    c = AdaptiveFriction(acrobot_design, psi1_gain=1.0)
    with pytest.raises(CertificationError, match="eq. 23"):
        c.with_laws(xi_dot=-c.xi_dot).certify()
    rhat = c.state_symbols[0]
    with pytest.raises(CertificationError):
        c.with_laws(u=c.u.subs(rhat, -rhat)).certify()
    # Dropping the exact derivative of Psi1 grad Vd for the printed diag{Hessian} term is caught too.
    s, d = c.system, c.design
    hess_diag = sp.diag(*[sp.diff(d.Vd, qi, 2) for qi in s.q])
    printed_term = s.G_dagger * c.Psi1 * hess_diag * s.Minv * sp.Matrix(s.p)
    exact_term = s.G_dagger * (c.Psi1 * d.grad_Vd).jacobian(s.q) * s.grad_p_H
    with pytest.raises(CertificationError):
        c.with_laws(u=c.u + exact_term - printed_term).certify()


def test_adaptive_friction_rejects_bad_gains(acrobot_design):
    s = acrobot_design.system
    with pytest.raises(GainError, match="positive definite"):
        AdaptiveFriction(acrobot_design, gamma=-1.0)
    with pytest.raises(GainError, match="semidefinite"):
        AdaptiveFriction(acrobot_design, psi1_gain=-0.5)
    with pytest.raises(GainError, match="G_perp Psi1 = 0"):
        AdaptiveFriction(acrobot_design, psi1=sp.eye(2))
    # Psi1 = G Xi with Xi not along G^T M^-1: the (1,1) block of (23) is indefinite.
    with pytest.raises(GainError, match="positive semidefinite"):
        AdaptiveFriction(acrobot_design, psi1=s.G * sp.Matrix([[1, 0]]))
    with pytest.raises(GainError, match="not both"):
        AdaptiveFriction(acrobot_design, psi1_gain=1.0, psi1=sp.zeros(2, 2))


def test_potential_parametrisation(disk_design):
    lp = linear_parametrisation(disk_design, ["theta"])
    q2 = disk_design.system.q[1]
    assert lp.F == sp.Matrix([0, -sp.sin(q2)])
    # Assumption 4 (F_d = F) does not hold for the design of §7.1: F_d = -alpha4 F.
    assert not lp.assumption4
    a4 = disk_design.constant("alpha4")
    assert all(simplify_residual(a + a4 * b, disk_design.system.q).zero for a, b in zip(lp.Fd, lp.F))
    with pytest.raises(ParametrisationError, match="inertia"):
        linear_parametrisation(disk_design, ["m2"])


def test_nonlinear_potential_is_refused():
    from idapbc import IDAPBCDesign, MechanicalSystem, Parameter

    q1, q2 = sp.symbols("q1 q2", real=True)
    th = Parameter("theta", 1.0)
    s = MechanicalSystem("toy", (q1, q2), sp.eye(2), th.symbol ** 2 * sp.cos(q2), sp.Matrix([1, 0]), (th,))
    d = IDAPBCDesign(s, sp.eye(2), th.symbol ** 2 * sp.cos(q2) + q1 ** 2, sp.Matrix([[1.0]]))
    with pytest.raises(ParametrisationError, match="not linear"):
        linear_parametrisation(d, ["theta"])


@pytest.mark.parametrize("cls,kw", [(AdaptivePotential, {}),
                                    (AdaptivePotentialST, {"psi1_gain": 1e-3, "psi2_gain": 0.05}),
                                    (AdaptivePotentialST, {"psi1_gain": 0.5})])
@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_potential_controllers_certify_and_reject_wrong_update_law(disk_design, cls, kw):
    c = cls(disk_design, **kw)
    report = c.certify()
    assert report.passed, report.format()
    assert not any(t in c.xi_dot.free_symbols | c.u.free_symbols for t in c.uncertain_symbols)
    with pytest.raises(CertificationError):
        c.with_laws(xi_dot=-c.xi_dot).certify()
    with pytest.raises(CertificationError):
        c.with_laws(xi_dot=2 * c.xi_dot + sp.Matrix([1e-3])).certify()


def test_prop3_reduces_to_prop2_without_transformation(disk_design):
    c2 = AdaptivePotential(disk_design)
    c3 = AdaptivePotentialST(disk_design)
    q = disk_design.system.q
    for a, b in zip(list(c2.u) + list(c2.xi_dot), list(c3.u) + list(c3.xi_dot)):
        assert simplify_residual(a - b, q).zero


def test_prop3_psi4_cannot_be_positive_at_the_equilibrium(disk_design):
    """Psi4(q_e, 0) = -psi2^2 kv (G^T Md^-1 G)^2 <= 0 whatever the gains (docs/adaptive-potential.md)."""
    for psi2 in (0.0, 0.05, -0.3):
        c = AdaptivePotentialST(disk_design, psi1_gain=1e-3, psi2_gain=psi2)
        d, s = c.design, c.system
        at_rest = {**dict(zip(s.q, d.q_e)), **{p: 0 for p in s.p}}
        value = float(c.Psi4[0].subs(at_rest).subs(c.subs()))
        Mdi = np.array(d.Md_inv.subs(c.subs()), dtype=float)
        G = np.array(s.G, dtype=float)
        kv = float(d.Kv[0, 0].subs(c.subs()))
        assert value == pytest.approx(-psi2 ** 2 * kv * (G.T @ Mdi @ G)[0, 0] ** 2, rel=1e-10, abs=1e-15)


def test_equilibria_are_a_continuum_in_the_estimate(disk_design, acrobot_design):
    """(q_e, 0, theta_hat) is an equilibrium for every theta_hat: the estimate cannot be forced to theta."""
    cases = [(AdaptivePotentialST(disk_design, psi1_gain=1e-3, psi2_gain=0.05), disk_design),
             (AdaptiveFriction(acrobot_design, psi1_gain=1.0), acrobot_design)]
    for c, d in cases:
        f = c.certification_field()
        s = d.system
        for th_hat in (-1.0, 0.0, 0.3, 5.0):
            sub = {**dict(zip(s.q, d.q_e)), **{p: 0 for p in s.p}, c.state_symbols[0]: th_hat,
                   c.uncertain_symbols[0]: 0.7}
            vals = np.array(f.subs(sub).subs(c.subs()), dtype=float)
            assert np.abs(vals).max() < 1e-12


def test_make_controller_registry(acrobot_design):
    assert isinstance(make_controller("ida-pbc", acrobot_design), IDAPBC)
    with pytest.raises(GainError, match="unknown controller"):
        make_controller("pid", acrobot_design)
    with pytest.raises(GainError, match="does not take"):
        make_controller("ida-pbc", acrobot_design, gamma=1.0)
