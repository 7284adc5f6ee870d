"""The model-file text ``idapbc design`` writes: TOML of a system, of its synthesised [design], of an MJCF import.

:func:`system_toml` writes a system's ``[system]`` and ``[parameters]`` tables,
:func:`design_table` the ``[design]`` table of a synthesised design (explicit Md, Vd, Kv, q_e,
and J2, box, derived constants and numeric fits where the method has them), ``_mjcf_model``
the model file of an MJCF import (the Acrobot form where there is one), and ``_toml_keys``
reads the top-level tables of a model file.  The format is docs/model-files.md; the command is
:mod:`idapbc.cli.design`.  SymPy and MuJoCo are imported only when called.
"""

from __future__ import annotations


def _toml_str(text: str) -> str:
    import json

    return json.dumps(text)  # a JSON string of printable text is a TOML basic string


def design_table(design, summary: dict) -> str:
    """The ``[design]`` table of a synthesised design, in the model-file format (docs/model-files.md)."""
    import sympy as sp

    md11 = design.Md[0, 0]
    coords = set(design.system.q)
    # constant Md: md11 is a root of the direction condition (a derived constant), else a free entry
    derived = not isinstance(md11, sp.Symbol) and not (md11.free_symbols & coords)
    Md = design.Md
    rows = [[("md11" if derived and (i, j) == (0, 0) else str(Md[i, j])) for j in range(Md.shape[1])]
            for i in range(Md.shape[0])]
    method = summary.get("method", "constant-md")
    where = "idapbc.design.acosta" if method == "acosta2005" else "idapbc.design.synthesis"
    lines = ["", f"# Synthesised by `idapbc design` ({method} method, {where}); see its JSON summary.",
             "[design]", f"name = {_toml_str(design.name)}",
             "Md = [" + ", ".join("[" + ", ".join(_toml_str(e) for e in r) + "]" for r in rows) + "]",
             f"Vd = {_toml_str(str(design.Vd))}", f"Kv = [[{_toml_str(str(design.Kv[0, 0]))}]]",
             "q_e = [" + ", ".join(repr(float(v)) for v in design.q_e) + "]"]
    if any(e != 0 for e in design.J2):
        lines.append("J2 = [" + ", ".join("[" + ", ".join(_toml_str(str(e)) for e in design.J2.row(i)) + "]"
                                         for i in range(design.J2.rows)) + "]")
    if getattr(design, "box", ()):
        lines.append("box = [" + ", ".join(f"[{lo!r}, {hi!r}]" for lo, hi in design.box) + "]"
                     "  # the design holds on this coordinate box")
    if derived:
        lines += ["", "[design.derived]", f"md11 = {_toml_str(str(md11))}"]
    if getattr(design, "tolerance", None) is not None:  # design.acosta_numeric.NumericDesign
        lines += ["", "# Md and Vd contain polynomial fits of numeric solutions: `idapbc verify` checks the matching",
                  "# equations on a grid (numeric, not a proof), at these parameter values only.",
                  "[design.numeric]", f"tolerance = {design.tolerance!r}",
                  f"note = {_toml_str('fits: ' + ', '.join(design.fits))}"]
    docs = {p.name: p.description for p in design.parameters}
    for p in design.parameters:
        lines += ["", f"[design.parameters.{p.name}]", f"value = {float(p.value)!r}",
                  f"description = {_toml_str(docs[p.name])}",
                  f"source = {_toml_str(summary['rules'].get(p.name, p.source))}"]
        if p.kind == "positive" or p.name in ("k_z", "kv"):
            lines.append('kind = "positive"')
    return "\n".join(lines) + "\n"


def _toml_list(items) -> str:
    return "[" + ", ".join(items) + "]"


def system_toml(system, comment: str) -> str:
    """``[system]`` and ``[parameters]`` of ``system`` in the model-file format (docs/model-files.md)."""
    n, m = system.n, system.m
    lines = [f"# {line}" for line in comment.splitlines()] + ["", "version = 1", "", "[system]",
                                                              f"name = {_toml_str(system.name)}"]
    if system.description:
        lines.append(f"description = {_toml_str(system.description)}")
    if system.source:
        lines.append(f"source = {_toml_str(system.source)}")
    lines += [f"coordinates = {_toml_list(_toml_str(q.name) for q in system.q)}",
              f"angles = {_toml_list('true' if a else 'false' for a in system.angles)}",
              "inertia = [" + ", ".join(_toml_list(_toml_str(str(system.M[i, j])) for j in range(n))
                                        for i in range(n)) + "]",
              f"potential = {_toml_str(str(system.V))}",
              "input = [" + ", ".join(_toml_list(_toml_str(str(system.G[i, j])) for j in range(m))
                                      for i in range(n)) + "]"]
    for p in system.parameters:
        lines += ["", f"[parameters.{p.name}]", f"value = {float(p.value)!r}", f"unit = {_toml_str(p.unit)}",
                  f"kind = {_toml_str(p.kind)}", f"description = {_toml_str(p.description)}",
                  f"source = {_toml_str(p.source)}"]
    return "\n".join(lines) + "\n"


def _mjcf_model(path: str):
    """(model-file text, note) of an MJCF file: the Acrobot form when it has one, else the chain as imported."""
    import os

    from idapbc.errors import ModelError
    from idapbc.model.sources import file_hash, load_mjcf_cached

    try:
        mm = load_mjcf_cached(path, file_hash(path))
        form = "the paper's Acrobot form (eqs. 55-56; c1..c5 fitted to the MJCF, idapbc.model.plants.mujoco.as_acrobot)"
    except ModelError as exc:
        from idapbc.model.plants.mujoco import load_mjcf

        mm = load_mjcf(path)
        form = f"the planar chain as imported (it has no Acrobot form: {exc})"
    friction = [float(v) for v in mm.plant.joint_friction]
    comment = (f"Written by `idapbc design` from the MJCF file {os.path.basename(path)}, in {form}.")
    if any(friction):
        comment += ("\nThe MJCF's joint damping is a plant property this file does not carry: add it with "
                    f"`idapbc simulate FILE --joint-friction {','.join(f'{v:g}' for v in friction)}`.")
    return system_toml(mm.system, comment), form


def _toml_keys(text: str) -> set:
    """Top-level keys of a TOML text (empty when it does not parse: the model loader then says why)."""
    import tomllib

    try:
        return set(tomllib.loads(text))
    except tomllib.TOMLDecodeError:
        return set()
