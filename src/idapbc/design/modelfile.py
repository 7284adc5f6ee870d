"""Model files with a design: the ``[design]`` table of a model file read into an :class:`IDAPBCDesign`
(docs/model-files.md).  The system part is read by :mod:`idapbc.model.modelfile`.
"""

from __future__ import annotations

import keyword

import sympy as sp

from idapbc.errors import IDAPBCError
from idapbc.model.expressions import _NAME_RE
from idapbc.model.modelfile import _DESIGN_KEYS, _RESERVED, _SOLVE_KEYS, ModelBundle, _Loader, read_model_text
from idapbc.model.systems.mechanical import MechanicalSystem


class DesignLoader(_Loader):
    """A :class:`idapbc.model.modelfile._Loader` that also builds the file's ``[design]``."""

    def design(self, system: MechanicalSystem, taken: dict[str, str]):
        from idapbc.design.ida_pbc import IDAPBCDesign
        from idapbc.design.matching import solve_potential_matching

        path = ("design",)
        des = self.table(self.data, (), "design", required=True)  # load() calls this only when present
        self.check_keys(des, path, _DESIGN_KEYS, required=("Md", "Kv"))
        taken = dict(taken)
        params = self.parameters(self.table(des, path, "parameters"), path + ("parameters",), taken)
        n, m = system.n, system.m
        coords = [s.name for s in system.q]
        names: dict[str, sp.Expr] = {s.name: s for s in system.q}
        names.update({p.name: p.symbol for p in system.parameters})
        names.update({p.name: p.symbol for p in params})
        sizes: dict[str, tuple[int, int]] = {}
        no_momenta = {s.name: "momenta may appear only in design.J2" for s in system.p}
        # Parameters that [system.potential_parameters] removed from the model (g of m2*g*(r1+r2)).
        no_momenta.update({
            k: "it no longer appears in the model: [system.potential_parameters] replaced the terms it entered"
            for k in self.base_parameter_names if k not in system.parameter_names})
        constant_only = {c: "this quantity must be constant" for c in coords}

        subs = {p.symbol: p.value for p in system.parameters}
        subs.update({p.symbol: p.value for p in params})
        derived = []
        for dname, value in (self.table(des, path, "derived") or {}).items():
            dpath = path + ("derived", dname)
            self.declared_name(dname, dpath, taken, "derived constant")
            const_names = {k: v for k, v in names.items() if k not in coords}
            expr, sizes[dname] = self.expr(value, dpath, const_names, sizes=sizes, measure=True, unavailable={
                **no_momenta, **{c: "derived constants must be constant" for c in coords}})
            # Its value at the nominal parameters must be a float (9**999 is exact, but not one).
            self.constant(None, dpath, None, subs, expr=expr)
            names[dname] = expr
            taken[dname] = f"the derived constant design.derived.{dname}"
            derived.append((dname, expr))

        Md = self.matrix(des["Md"], path + ("Md",), (n, n), names, unavailable=no_momenta, sizes=sizes)
        const_names = {k: v for k, v in names.items() if k not in coords}
        Kv = self.matrix(des["Kv"], path + ("Kv",), (m, m), const_names, sizes=sizes, scalar_ok=True,
                         unavailable={**no_momenta, **{c: "Kv must be constant" for c in coords}})
        J2 = None
        if "J2" in des:
            J2 = self.matrix(des["J2"], path + ("J2",), (n, n), {**names, **{s.name: s for s in system.p}},
                             sizes=sizes)
        q_e = None
        if "q_e" in des:
            raw = des["q_e"]
            if not isinstance(raw, list) or len(raw) != n:
                raise self.error(path + ("q_e",), f"must be an array of {n} numbers (the target configuration)")
            q_e = tuple(self.constant(v, path + ("q_e",), const_names, subs, detail=f", entry {i + 1}",
                                      unavailable={**no_momenta, **constant_only}) for i, v in enumerate(raw))

        box = self.box(des.get("box"), path + ("box",), n) if "box" in des else ()

        has_vd, has_solve = "Vd" in des, "potential" in des
        if has_vd == has_solve:
            raise self.error(path, "give exactly one of design.Vd (the desired potential) or a "
                             "[design.potential] table with solve = true (solve the matching equation)")
        if has_vd:
            Vd = self.expr(des["Vd"], path + ("Vd",), names, unavailable=no_momenta, sizes=sizes)
        else:
            Vd = self.solved_potential(system, Md, des, names, sizes, no_momenta, solve_potential_matching)

        printed = []
        for pname, value in (self.table(des, path, "printed") or {}).items():
            value = self.number(value, path + ("printed", pname), "a finite number (the printed value)")
            printed.append((pname, float(value)))
        name = self.string(des, path, "name", f"IDA-PBC design for {system.name} ({self.source})")
        numeric = self.table(des, path, "numeric")
        try:
            if numeric is not None:  # fitted Md/Vd (design.acosta_numeric): matching checked on a grid only
                from idapbc.design.acosta_numeric import NumericDesign

                self.check_keys(numeric, path + ("numeric",), ("tolerance", "note"), required=("tolerance",))
                if not box:
                    raise self.error(path + ("numeric",), "a numeric design needs design.box (where its fits hold)")
                tol = float(self.number(numeric["tolerance"], path + ("numeric", "tolerance")))
                return NumericDesign(system, Md, Vd, Kv, J2, q_e or (), tuple(params), tuple(derived),
                                     tuple(printed), name=name, box=box, tolerance=tol)
            if box:  # a local design (Md(q) of design.acosta): checked and sampled on its box
                from idapbc.design.acosta import BoxedDesign

                return BoxedDesign(system, Md, Vd, Kv, J2, q_e or (), tuple(params), tuple(derived),
                                   tuple(printed), name=name, box=box)
            return IDAPBCDesign(system, Md, Vd, Kv, J2, q_e or (), tuple(params), tuple(derived), tuple(printed),
                                name=name)
        except IDAPBCError as exc:
            raise self.error(path, str(exc)) from None

    def box(self, raw, path: tuple, n: int) -> tuple:
        """``design.box``: n pairs [lo, hi] of numbers, the coordinate range the design claims."""
        if not isinstance(raw, list) or len(raw) != n or not all(isinstance(b, list) and len(b) == 2 for b in raw):
            raise self.error(path, f"must be an array of {n} [lo, hi] pairs of numbers (the coordinate range on "
                             "which the design holds), e.g. [[-1.2, 1.2], [-2, 2]]")
        out = []
        for i, (lo, hi) in enumerate(raw):
            lo, hi = (float(self.number(v, path, detail=f", pair {i + 1}")) for v in (lo, hi))
            if not lo < hi:
                raise self.error(path, f"pair {i + 1} is [{lo:g}, {hi:g}]; need lo < hi")
            out.append((lo, hi))
        return tuple(out)

    def solved_potential(self, system, Md, des, names, sizes, no_momenta, solve):
        path = ("design", "potential")
        pot = self.table(des, ("design",), "potential", required=True)  # called only when present
        self.check_keys(pot, path, _SOLVE_KEYS, required=("solve",))
        if pot["solve"] is not True:
            raise self.error(path + ("solve",), "must be true; to give Vd yourself, remove [design.potential] "
                             "and set design.Vd")
        var = self.string(pot, path, "variable", "z")
        if not _NAME_RE.match(var) or var in names or var in _RESERVED or keyword.iskeyword(var):
            raise self.error(path + ("variable",), f"{var!r} cannot name the homogeneous argument: it must be a "
                             "fresh name, not a coordinate, parameter, function or keyword")
        try:
            sol = solve(system, Md)
        except IDAPBCError as exc:
            raise self.error(path, f"cannot solve the potential-energy matching equation: {exc}; give "
                             "design.Vd instead") from None
        if len(sol.homogeneous) != 1:
            raise self.error(path, f"the homogeneous solution has {len(sol.homogeneous)} arguments; "
                             "[design.potential] handles one (underactuation degree one); give design.Vd")
        zsym = sp.Dummy(var, real=True)
        phi_names = {k: v for k, v in names.items() if k not in {s.name for s in system.q}}
        phi_names[var] = zsym
        unavailable = {**no_momenta, **{s.name: f"the free part of Vd depends on the coordinates only through "
                                                f"{var} = {sol.homogeneous[0]}" for s in system.q}}
        phi = self.expr(pot.get("homogeneous", 0), path + ("homogeneous",), phi_names, sizes=sizes,
                        unavailable=unavailable)
        return sol.particular + phi.xreplace({zsym: sol.homogeneous[0]})



def load_model(path) -> ModelBundle:
    """Read the TOML model file at ``path`` (system and design); raise :class:`ModelFileError` if it is malformed."""
    return DesignLoader(*read_model_text(path)).load()


def loads_model(text: str, *, source: str = "<string>") -> ModelBundle:
    """Read a model (system and design) from TOML ``text``; ``source`` names it in error messages."""
    return DesignLoader(*read_model_text(text, source=source, text=True)).load()
