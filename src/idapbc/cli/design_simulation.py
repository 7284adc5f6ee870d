"""The [simulation] table of a designed model file: an x0 the closed loop keeps near q_e, and a t1.

:func:`initial_state` displaces q_e on the first coordinate by the largest offset of
:data:`X0_OFFSETS` whose start, at rest, lies in the connected part of a sublevel set of Vd that
stays inside the box and below every other critical value of Vd (``_sublevel_inside`` follows
it on a :data:`BASIN_GRID` grid); :func:`settle_time` sizes t1 by the slowest linearised mode;
:func:`simulation_table` writes both with a comment saying how they were chosen.  Used by
:mod:`idapbc.cli.design`; NumPy, SciPy and SymPy are imported only when called.
"""

from __future__ import annotations

#: x0 of the written [simulation]: q_e plus the largest of these offsets (rad or m) on the first
#: coordinate for which the region the closed loop cannot leave passes the checks (:func:`initial_state`).
X0_OFFSETS = (0.3, 0.2, 0.1, 0.05, 0.02, 0.01, 0.005)


def initial_state(design) -> tuple[list[float], str]:
    """x0 of the written [simulation] and how it was chosen: q_e displaced on the first coordinate by
    the largest offset of :data:`X0_OFFSETS` (at most half the way to the edge of the design's box)
    whose start lies in the region the closed loop cannot leave, at rest.

    Started at rest, Hd(x0) = Vd(q0), and Hd does not increase (eq. 4), so the state stays in the
    connected part of {Vd <= Vd(q0)} around q_e.  When Vd(q0) is below every other critical value of
    Vd above Vd(q_e) and below Vd's minimum on the boundary of the box (the global analysis of Vd that
    ``idapbc verify`` runs, :func:`idapbc.design.critical_points.analyse_vd`, on its default box, or
    the design's box), that part lies inside the box, where the design's checks hold, and holds no
    critical point of Vd but q_e."""
    import numpy as np

    from idapbc.design.critical_points import analyse_vd

    s = design.system
    n = s.n
    q_e = np.array(design.q_e, dtype=float)
    unit = s.coordinate_units[0] if s.coordinate_units else ("rad" if s.angles[0] else "m")
    an = analyse_vd(design)
    f = _vd_function(design)
    v_e = float(an.Vd_qe)
    others = [float(p.Vd) for p in an.points if not p.is_target and p.Vd > v_e + 1e-9 * max(1.0, abs(v_e))]
    barrier = min(others, default=np.inf)
    inside = _sublevel_inside(design, an.box)
    room = 0.5 * (float(an.box[0][1]) - q_e[0])  # half the way to the box's edge at most
    chosen = None
    for delta in sorted({min(d, room) for d in X0_OFFSETS}, reverse=True):
        q0 = q_e.copy()
        q0[0] += delta
        if f(q0) < barrier and inside(f(q0)):
            chosen = delta
            break
    delta = chosen if chosen is not None else min(X0_OFFSETS)
    x0 = [float(v) for v in q_e] + [0.0] * n
    x0[0] += delta
    box = "the design's box" if getattr(design, "box", ()) else "the box of `idapbc verify`'s Vd analysis"
    start = f"x0 = q_e + {delta:.4g} {unit} on {s.q[0].name} (the first coordinate), at rest"
    gap = "no other critical value" if not np.isfinite(barrier) else f"{barrier - v_e:.4g}"
    if chosen is not None:
        why = (f"{start}, the largest of {', '.join(f'{d:g}' for d in X0_OFFSETS)} with Hd(x0) - Vd(q_e) = "
               f"{f(np.array(x0[:n])) - v_e:.4g} below the lowest other critical value of Vd ({gap} above "
               f"Vd(q_e)) and {{Vd <= Hd(x0)}} around q_e inside {box}: Hd, non-increasing, keeps the state "
               "near q_e (larger starts may converge too: try --x0)")
    else:
        why = (f"{start}: even this start has Hd(x0) above the lowest other critical value of Vd ({gap} above "
               f"Vd(q_e)) or {{Vd <= Hd(x0)}} reaching the edge of {box}, so nothing confines the state near q_e; "
               "choose x0 yourself")
    return x0, why


#: Points per axis of the grid on which :func:`_sublevel_inside` follows the sublevel set of Vd.
BASIN_GRID = 241


def _sublevel_inside(design, box):
    """``inside(level)``: whether the connected part of {Vd <= level} around q_e stays off the edge of
    ``box`` (sampled on a :data:`BASIN_GRID`-per-axis grid; n = 2, else always True)."""
    import numpy as np
    from scipy import ndimage

    from idapbc.core.lambdify import numpy_function

    s = design.system
    if s.n != 2:
        return lambda level: True
    axes = [np.linspace(lo, hi, BASIN_GRID) for lo, hi in box]
    Q = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    with np.errstate(all="ignore"):
        V = np.broadcast_to(np.asarray(numpy_function([s.q], design.numeric(design.Vd))(Q), dtype=float),
                            Q.shape[:-1])
    V = np.where(np.isfinite(V), V, np.inf)
    ie = tuple(int(np.argmin(np.abs(ax - v))) for ax, v in zip(axes, design.q_e))

    def inside(level: float) -> bool:
        lab, _ = ndimage.label(V <= level)
        if lab[ie] == 0:
            return True  # below the grid's value at q_e: a part smaller than one cell
        comp = lab == lab[ie]
        return not (comp[0].any() or comp[-1].any() or comp[:, 0].any() or comp[:, -1].any())
    return inside


def _vd_function(design):
    import numpy as np

    from idapbc.core.lambdify import numpy_function

    fn = numpy_function([design.system.q], design.numeric(design.Vd))
    return lambda q: float(np.asarray(fn(np.asarray(q, dtype=float)), dtype=float))


def settle_time(decay_rate: float) -> tuple[float, str]:
    """t1 of the written [simulation]: ten time constants of the slowest linearised mode, rounded up
    to 5 s, at least 10 s and at most 1000 s; and how it was chosen."""
    import math

    if not (decay_rate > 0 and math.isfinite(decay_rate)):
        return 100.0, "t1 = 100 s: the linearised closed loop has no positive decay rate to size it by"
    tau = 1.0 / decay_rate
    t1 = min(1000.0, max(10.0, 5.0 * math.ceil(10.0 * tau / 5.0)))
    why = (f"t1 = {t1:g} s: ten time constants of the slowest mode of the closed loop linearised at (q_e, 0) "
           f"(decay rate {decay_rate:.4g} 1/s, time constant {tau:.3g} s), rounded up to 5 s"
           + (" (capped at 1000 s)" if t1 == 1000.0 and 10 * tau > 1000 else ""))
    return t1, why


def simulation_table(design, decay_rate: float) -> tuple[str, dict]:
    """The ``[simulation]`` table of a designed file (x0 and t1 with a comment saying how they were chosen)."""
    x0, why_x0 = initial_state(design)
    t1, why_t1 = settle_time(decay_rate)
    import textwrap

    comment = textwrap.wrap(f"Chosen by `idapbc design`: {why_x0}; {why_t1}.", width=100)
    text = "\n".join(["", *(f"# {line}" for line in comment), "[simulation]",
                      "x0 = [" + ", ".join(repr(v) for v in x0) + "]", f"t1 = {t1!r}"]) + "\n"
    return text, {"x0": x0, "t1": t1, "x0_rule": why_x0, "t1_rule": why_t1}
