"""``idapbc import dfki FILE --robot acrobot|pendubot --out model.toml``: a model file from another format.

``dfki``: a parameter file of DFKI's double pendulum (``model_parameters.yml`` of
github.com/dfki-ric-underactuated-lab/double_pendulum; keys m1 m2 l1 l2 r1 r2 b1 b2 cf1 cf2 g I1 I2
Ir gr tl1 tl2), read by a strict flat-YAML reader, as the acrobot (elbow driven) or the pendubot
(shoulder driven).  The written model file (docs/model-files.md) has their M(q) and V(q) in idapbc's
coordinates, q = 0 upright: q1 = q1_dfki - pi, q2 = q2_dfki (docs/systems/dfki-double-pendulum.md).
Its friction and torque limit are plant properties, which a model file does not carry: a comment at
its top gives them and the simulate options that apply them.  ``idapbc design model.toml`` then
synthesises a controller, or says why none of its methods gives one.
"""

from __future__ import annotations

from idapbc.cli.options import HelpFormatter, Option, add_options
from idapbc.cli.parsing import finite_float

OPTIONS = [
    Option(("--robot",), None, "configuration: acrobot (elbow driven) | pendubot (shoulder driven)", None,
           {"choices": ("acrobot", "pendubot"), "required": True}),
    Option(("--u-max",), None, "torque limit of the driven joint, N m, noted in the file", "the file's limit "
           "of the driven joint if the file is for this robot (the other joint's is 0), else 6 N m (RealAIGym) "
           "or the file's limit if lower", {"type": finite_float}),
    Option(("--out",), None, "write the model file here", "print it"),
]


def register(sub) -> None:
    p = sub.add_parser("import", help="write a model file from another format (dfki)", description=__doc__,
                       formatter_class=HelpFormatter)
    kinds = p.add_subparsers(dest="format", metavar="FORMAT", required=True, help="dfki (DFKI double pendulum)")
    d = kinds.add_parser("dfki", help="a DFKI double-pendulum model_parameters.yml", description=__doc__,
                         formatter_class=HelpFormatter)
    d.add_argument("file", help="the model_parameters.yml to read")
    add_options(d, OPTIONS)
    d.set_defaults(func=run)


def _comment(text: str) -> str:
    """``text`` safe inside a TOML comment: control characters (newlines too) escaped."""
    from idapbc.core.fileio import safe_text

    return safe_text(text).replace("\n", "\\n")


def dfki_comment(dp, path: str, digest: str) -> str:
    """The comment at the top of the written file: where it comes from, the conventions, the plant."""
    v = dp.value
    joint = dp.actuated_joint
    where = "elbow" if joint == 2 else "shoulder"
    tl1, tl2 = dp.torque_limits
    lines = [
        f"Written by `idapbc import dfki` from {_comment(path)} (sha256 {digest[:16]}) as the {dp.robot} "
        f"({where} driven, G = e{joint}).",
        "DFKI double pendulum (dfki-ric-underactuated-lab/double_pendulum, src/python/double_pendulum/model/"
        "plant.py, docs/text/dynamics.rst).",
        "Their angles are measured from the hanging position; here q = 0 is upright: q1 = q1_dfki - pi, "
        "q2 = q2_dfki (relative elbow angle),",
        "velocities and torques unchanged, p = M(q) qdot.  I1, I2 are inertias about the shoulder and elbow "
        "axes; Ir [[gr^2 + 1, -gr], [-gr, gr^2]]",
        "is the motors' share of M (both motors, whichever is driven).  l2 = "
        f"{v('l2')!r} m enters only the kinematics.",
        "Plant properties, not carried by a model file: viscous joint friction b = "
        f"{v('b1')!r}, {v('b2')!r} N m s/rad, Coulomb friction",
        f"cf atan(100 qdot) with cf = {v('cf1')!r}, {v('cf2')!r} N m, and the limit u_max = {dp.u_max!r} N m "
        f"on joint {joint} (the file: tl1 = {tl1!r}, tl2 = {tl2!r}).",
        "With a [design] (idapbc design), simulate them with: --joint-friction "
        f"{v('b1')!r},{v('b2')!r} --u-max {dp.u_max!r} --param friction_coulomb_q1={v('cf1')!r} "
        f"--param friction_coulomb_q2={v('cf2')!r}",
        f"(from Python: idapbc.model.systems.dfki.load(FILE, {dp.robot!r}).plant()).",
    ]
    return "\n".join(lines)


def run(args) -> int:
    import hashlib
    import sys

    from idapbc.cli.design_toml import system_toml
    from idapbc.core.fileio import atomic_write_text
    from idapbc.core.flat_yaml import read_text
    from idapbc.design.modelfile import loads_model
    from idapbc.model.systems import dfki

    raw = read_text(args.file)  # read once: the digest is of the text that was parsed
    digest = hashlib.sha256(raw.encode("utf-8")).hexdigest()
    dp = dfki.loads(raw, args.robot, source=args.file, u_max=args.u_max)
    text = system_toml(dp.system, dfki_comment(dp, dp.source, digest))
    loads_model(text, source=args.out or "<import>")  # the written file loads, or nothing is written
    if args.out:
        atomic_write_text(args.out, text)
        print(f"wrote {args.out}: {dp.system.description}; u_max = {dp.u_max:g} N m on joint {dp.actuated_joint}")
    else:
        sys.stdout.write(text)
    return 0
