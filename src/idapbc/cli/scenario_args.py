"""From parsed command-line arguments to a :class:`idapbc.runs.scenario.Scenario`.

:func:`scenario_from_args` starts from ``--scenario FILE`` (if given) and applies every flag of
:func:`idapbc.cli.options.system_options`: system (with a model file's sha256), controller and
its gains, estimator and its gains, friction, torque limits, initial state, horizon and solver
options; a flag the chosen controller or estimator does not take is a one-line error, as in
the library.  The options themselves are declared in :mod:`idapbc.cli.options`.
"""

from __future__ import annotations

from typing import Any

from idapbc.cli.parsing import assignments, floats, parse_gain
from idapbc.core.fileio import check_memory
from idapbc.errors import SimulationInputError

#: Bytes one output time of a trajectory may take (states, inputs, storage; 2 * 12 coordinates and
#: a controller state, with room for the copies the batch and the outputs keep).
SAMPLE_BYTES = 8 * 4 * 30


# --------------------------------------------------------------------------- from arguments to a Scenario

def scenario_from_args(args, *, sweep: bool = False):
    """The :class:`Scenario` the parsed arguments describe (``--scenario`` then the flags)."""
    from idapbc.core.registry import controller as controller_entry
    from idapbc.model.sources import file_hash, is_model_file
    from idapbc.runs.scenario import Scenario

    base = Scenario.from_file(args.scenario) if getattr(args, "scenario", None) else None
    if base is None and not args.system:
        raise SimulationInputError("system: give a system (a registered system such as acrobot, or a .toml model file) or --scenario FILE")
    changes: dict[str, Any] = {}
    if args.system and (base is None or args.system != base.system):
        changes["system"] = args.system
        changes["system_hash"] = file_hash(args.system) if is_model_file(args.system) else None
    if args.controller is not None and (base is None or args.controller != base.controller):
        changes["controller"] = args.controller
        if base is not None:
            changes["gains"] = {}
    key = changes.get("controller") or (base.controller if base else "ida-pbc")
    entry = controller_entry(key)
    gains = dict(changes.get("gains", base.gains if base else {}))
    for g in entry.gains:
        if not g.cli:
            continue
        raw = getattr(args, g.cli_flag[2:].replace("-", "_"), None)
        if raw is None:
            continue
        gains[g.name] = parse_gain(g, raw)
    # a flag given for a gain this controller does not take is an error, as in the library
    from idapbc.core.registry import cli_gains

    for flag, users in cli_gains().items():
        if getattr(args, flag[2:].replace("-", "_"), None) is not None and key not in [k for k, _ in users]:
            from idapbc.errors import GainError

            raise GainError(f"controller {key!r} does not take {users[0][1].name} ({flag}); it takes "
                            f"{', '.join(g.name for g in entry.gains) or 'no options'}")
    changes["gains"] = gains
    if args.friction is not None:
        changes["friction"] = floats(args.friction, "friction")
    if args.joint_friction is not None:
        changes["joint_friction"] = floats(args.joint_friction, "joint_friction")
    if not sweep and args.param:
        changes["params"] = dict(base.params if base else {}, **assignments(args.param, "params"))
    if getattr(args, "u_max", None) is not None:
        changes["u_max"] = floats(args.u_max, "u_max")
    if args.x0 is not None:
        changes["x0"] = floats(args.x0, "x0")
    xi0 = args.xi0
    theta = getattr(args, "theta_hat0", None)
    if theta is not None:
        if xi0 is not None:
            raise SimulationInputError("xi0: give --xi0 or --theta-hat0, not both")
        xi0 = theta
    if xi0 is not None:
        changes["xi0"] = floats(xi0, "xi0")
    for name in ("t1", "solver", "rtol", "atol", "max_steps", "samples", "sample_period", "noise_std",
                 "noise_seed"):
        value = getattr(args, name, None)
        if value is not None:
            changes[name] = value
    _estimator_changes(args, base, changes, sweep)
    if args.samples is not None:  # one trajectory's output (a sweep also bounds samples x chunk)
        check_memory("samples", args.samples, SAMPLE_BYTES, "output times")
    if base is None:
        return Scenario(**changes)
    return base.replace(**changes)


def _estimator_changes(args, base, changes: dict, sweep: bool) -> None:
    """--estimator, --estimator-mode and the --est-* gains into ``changes``."""
    from idapbc.core.registry import cli_estimator_gains
    from idapbc.errors import GainError

    est = getattr(args, "estimator", None)
    if est is not None and est.lower() in ("none", "off"):
        changes.update(estimator=None, estimator_mode=None, estimator_gains={})
        est = None
    elif est is not None and (base is None or est != base.estimator):
        changes.update(estimator=est, estimator_gains={})
    key = changes["estimator"] if "estimator" in changes else (base.estimator if base else None)
    if getattr(args, "estimator_mode", None) is not None:
        changes["estimator_mode"] = args.estimator_mode
    gains = dict(changes.get("estimator_gains", base.estimator_gains if base else {}))
    for flag, users in cli_estimator_gains().items():
        raw = getattr(args, flag[2:].replace("-", "_"), None)
        if raw is None:
            continue
        if key is None:
            raise SimulationInputError(f"estimator: {flag} is a gain of an estimator; give --estimator too")
        g = dict(users).get(key)
        if g is None:
            raise GainError(f"the {key} estimator does not take {users[0][1].name} ({flag}); it takes "
                            f"{', '.join(gg.name for k, gg in users if k == key) or 'other gains'} "
                            f"(see 'idapbc simulate --help')")
        gains[g.name] = parse_gain(g, raw)
    if gains != dict(base.estimator_gains if base else {}):
        changes["estimator_gains"] = gains
    if sweep and key == "concurrent":
        raise SimulationInputError("estimator: sweep cannot run the concurrent estimator (its recorded stack is a "
                                   "sampled memory the batch integrator does not update); use --estimator drem or "
                                   "gradient, or idapbc simulate per run")
