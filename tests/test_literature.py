"""Zoo designs compared with published ones (docs/systems/*.md, "Comparison with the publication").

Inertia-wheel pendulum: Ortega, Spong, Gómez-Estern & Blankenstein (IEEE TAC 47(8), 2002) write the
model in absolute angles (pendulum theta1, wheel theta2), M = diag(Ia, Ib), G = [-1, 1]^T,
V = m3 (cos theta1 - 1), with Md = [[b1, b2], [b2, b3]] and

    Vd = Ia m3 / (b1 + b2) cos theta1 + kp/2 (theta2 + g2 theta1)^2,  g2 = -Ia (b2 + b3) / (Ib (b1 + b2)).

The printed paper was not at hand: this is the design as two public re-implementations transcribe it
(swankun/MLBasedESCZoo.jl src/iwp/idapbc.jl; LeonardoCorral04/ESPACILAG_IDA-PBC_equivalence_IWP
IDA_PBC_IWP_nbt.m, which replicates Sandoval et al., IFAC 2020, "derived from" Ortega et al. 2002).
Our model uses the relative wheel angle q2 = theta2 - theta1, so the comparison goes through that
point transformation.  Everything below is symbolic; nothing is transcribed into the library.
"""

from __future__ import annotations

import sympy as sp

from idapbc.design.inertia_wheel import inertia_wheel_design

# Absolute-angle side (the publication's coordinates).
th1, th2, pa1, pa2 = sp.symbols("theta1 theta2 pa1 pa2", real=True)
Ia, Ib, b1, b2, b3, kpo, kvo = sp.symbols("Ia Ib b1 b2 b3 kpo kvo", positive=True)
T = sp.Matrix([[1, 0], [-1, 1]])  # (q1, q2) = T (theta1, theta2)
TinvT = T.inv().T


def _published(m3):
    """Model, Md, Vd and the IDA-PBC law in absolute angles, computed here with plain SymPy."""
    M = sp.diag(Ia, Ib)
    G = sp.Matrix([-1, 1])
    V = m3 * (sp.cos(th1) - 1)
    Md = sp.Matrix([[b1, b2], [b2, b3]])
    g2 = -Ia * (b2 + b3) / (Ib * (b1 + b2))
    Vd = Ia * m3 / (b1 + b2) * sp.cos(th1) + kpo / 2 * (th2 + g2 * th1) ** 2
    q, p = sp.Matrix([th1, th2]), sp.Matrix([pa1, pa2])
    grad = lambda f: sp.Matrix([sp.diff(f, v) for v in q])  # noqa: E731
    u = ((G.T * G).inv() * G.T * (grad(V) - Md * M.inv() * grad(Vd)))[0] - kvo * (G.T * Md.inv() * p)[0]
    return M, G, V, Md, Vd, g2, u, grad


def _our_design_in_absolute_angles():
    d = inertia_wheel_design()
    s = d.system
    I1, I2, m3 = (s.symbol(n) for n in ("I1", "I2", "m3"))
    a1, a2, a3, kp, kv = (prm.symbol for prm in d.parameters)
    q1, q2 = s.q
    p1, p2 = s.p
    g2 = -Ia * (b2 + b3) / (Ib * (b1 + b2))
    subs = {I1: Ia + Ib, I2: Ib, a1: b1 + 2 * b2 + b3, a2: b2 + b3, a3: b3,
            kp: kpo * (1 + g2) ** 2, kv: kvo}
    # q = T theta and p = T^-T p_abs (p1 = pa1 + pa2, p2 = pa2).
    point = {q1: th1, q2: th2 - th1, p1: pa1 + pa2, p2: pa2}
    return d, m3, subs, point


def test_inertia_wheel_model_is_the_absolute_angle_model_transformed():
    d, m3, subs, point = _our_design_in_absolute_angles()
    M, G, V, *_ = _published(m3)
    s = d.system
    assert sp.simplify(s.M.subs(subs) - TinvT * M * T.inv()) == sp.zeros(2, 2)
    assert sp.simplify(s.G - TinvT * G) == sp.zeros(2, 1)
    assert sp.simplify(s.V.subs(point) - V) == 0


def test_published_inertia_wheel_vd_solves_the_matching_pde():
    m3 = sp.Symbol("m3", positive=True)
    M, G, V, Md, Vd, _, _, grad = _published(m3)
    G_perp = sp.Matrix([[1, 1]])
    assert sp.simplify((G_perp * (grad(V) - Md * M.inv() * grad(Vd)))[0]) == 0


def test_inertia_wheel_design_equals_published_after_point_transformation():
    """Md, Vd and u of our family equal the published ones with a1 = b1 + 2 b2 + b3, a2 = b2 + b3,
    a3 = b3 and kp = kpo (1 + g2)^2 (the wheel coordinate z is rescaled by 1/gamma = 1 + g2)."""
    d, m3, subs, point = _our_design_in_absolute_angles()
    _, _, _, Md, Vd, _, u, _ = _published(m3)
    assert sp.simplify(d.Md.subs(subs) - TinvT * Md * T.inv()) == sp.zeros(2, 2)
    assert sp.simplify(d.Vd.subs(subs).subs(point) - Vd) == 0
    assert sp.simplify(d.u[0].subs(subs).subs(point) - u) == 0
    # Our minimum condition a2 > a1 is b1 + b2 < 0 in the publication's constants.
    a1, a2 = d.parameters[0].symbol, d.parameters[1].symbol
    assert sp.simplify((a2 - a1).subs(subs) + (b1 + b2)) == 0


def test_published_law_reproduces_the_transcribed_numbers():
    """u = g1 sin theta1 + kz (theta2 + g2 theta1) + kv k3 (p2 + k4 p1) with the constants printed in
    the Corral/Sandoval transcription (m11 = 0.1, m22 = 0.2, m3 = 10, a = (1, -1.5, 6), kp = 3.75):
    g1 = 30, g2 = 4.5, and the Vd gain k1 = kp k2 = 0.1 with k2 = -Ib (b1 + b2) / Delta."""
    m3 = sp.Symbol("m3", positive=True)
    *_, g2, u, _ = _published(m3)
    delta = b1 * b3 - b2 ** 2
    k2 = -Ib * (b1 + b2) / delta
    k3, k4 = -(b1 + b2) / delta, -(b2 + b3) / (b1 + b2)
    g1 = b2 * m3 / (b1 + b2)
    law = g1 * sp.sin(th1) + kpo / k2 * (th2 + g2 * th1) + kvo * k3 * (pa2 + k4 * pa1)
    assert sp.simplify(u - law) == 0
    vals = {Ia: sp.Rational(1, 10), Ib: sp.Rational(1, 5), m3: 10, b1: 1, b2: sp.Rational(-3, 2), b3: 6}
    assert g1.subs(vals) == 30
    assert g2.subs(vals) == sp.Rational(9, 2)
    # kz = kpo / k2 = 3.75 when the Vd gain kpo is 0.1.
    assert (sp.Rational(1, 10) / k2).subs(vals) == sp.Rational(15, 4)


def test_design_from_published_constants_verifies_exactly():
    from idapbc.design.inertia_wheel_published import inertia_wheel_design_published

    d = inertia_wheel_design_published()
    report = d.verify()
    assert report.passed, report.format()
    for name in ("kinetic-energy matching", "potential-energy matching"):
        assert report.check(name).symbolic == "0 (exact)"
    v = d.values()
    got = (v["I1"], v["a1"], v["a2"], v["a3"], v["kp"])
    assert max(abs(a - b) for a, b in zip(got, (0.3, 4.0, 4.5, 6.0, 0.1 * 5.5 ** 2))) < 1e-12
    # The published Vd at one absolute-angle point equals ours at the transformed point.
    t1, t2 = 0.7, -0.4
    vd_pub = 0.1 * 10 / (1 - 1.5) * float(sp.cos(t1)) + 0.1 / 2 * (t2 + 4.5 * t1) ** 2
    q1, q2 = d.system.q
    ours = float(d.Vd.subs(d.subs()).subs({q1: t1, q2: t2 - t1}))
    assert abs(ours - vd_pub) < 1e-12


def test_design_from_published_constants_converges_from_the_published_initial_condition():
    """From rest at theta = (3.14, 0) (the replication's initial condition), 40 s."""
    import numpy as np

    import idapbc
    from idapbc import simulate
    from idapbc.control.controllers.classical import IDAPBC
    from idapbc.design.inertia_wheel_published import inertia_wheel_design_published

    idapbc.configure()
    d = inertia_wheel_design_published()
    sol = simulate(d.system, IDAPBC(d), (3.14, -3.14, 0.0, 0.0), 40.0, samples=401)
    assert sol.success, sol.message
    theta2 = sol.q[:, 0] + sol.q[:, 1]
    assert abs(sol.q[-1, 0]) < 1e-2 and abs(theta2[-1]) < 5e-2 and np.abs(sol.p[-1]).max() < 5e-2
    assert np.all(np.diff(sol.Hd) <= 1e-9 * max(1.0, abs(sol.Hd[0])))
    assert sol.Hd[-1] < 1e-2 * sol.Hd[0]


def test_unattributed_global_pvtol_vd_needs_an_indefinite_constant_md():
    """guanjunchen/Stabilization_algorithm's PVTOL Vd = g (1 - cos th)/w3 + p1/2 X^2 + p2/2 Y^2
    (X = x + a sin th, Y = y + a (1 - cos th), a = -lam/w3) solves the potential-energy matching
    G_perp (grad V - Md grad Vd) = 0 (M = I, G_perp = [cos, sin, -eps]) for a constant Md only with
    Md = diag(lam, lam, -w3/eps): with w3 > 0 (a minimum of Vd at hover) Md33 < 0, as
    docs/systems/vtol.md predicts for every constant-Md design that is not local in theta."""
    x, y, th = sp.symbols("x y theta", real=True)
    g, eps, lam, w3, k1, k2 = sp.symbols("g eps lam w3 k1 k2", positive=True)
    m = sp.symbols("m11 m12 m13 m22 m23 m33", real=True)
    Md = sp.Matrix([[m[0], m[1], m[2]], [m[1], m[3], m[4]], [m[2], m[4], m[5]]])
    a = -lam / w3
    X, Y = x + a * sp.sin(th), y + a * (1 - sp.cos(th))
    Vd = g * (1 - sp.cos(th)) / w3 + k1 / 2 * X ** 2 + k2 / 2 * Y ** 2
    grad = lambda f: sp.Matrix([sp.diff(f, v) for v in (x, y, th)])  # noqa: E731
    G_perp = sp.Matrix([[sp.cos(th), sp.sin(th), -eps]])
    res = sp.expand((G_perp * (grad(g * y) - Md * grad(Vd)))[0])
    # Coefficients in x, y and in cos/sin harmonics must all vanish.
    poly = sp.Poly(res, x, y)
    eqs = []
    for c in poly.coeffs():
        c = sp.expand(sp.expand_trig(c).rewrite(sp.exp))
        eqs += sp.Poly(sp.expand(c * sp.exp(2 * sp.I * th)), sp.exp(sp.I * th)).coeffs()
    sol = sp.solve(eqs, m, dict=True)
    assert sol == [{m[0]: lam, m[1]: 0, m[2]: 0, m[3]: lam, m[4]: 0, m[5]: -w3 / eps}]
