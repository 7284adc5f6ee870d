"""idapbc: verified IDA-PBC and adaptive IDA-PBC for underactuated mechanical systems.

One module per command (with a few helper modules: argument parsing, the scenario from the
arguments, the design command's TOML and simulation table); the options they share are declared
once in :mod:`.options`.
``idapbc --help``, ``--version`` and argument errors import neither JAX, SymPy nor matplotlib
(commands import them when they run).  Every command calls :func:`idapbc.configure` first.

Errors of ours are printed as one line ``idapbc: error: ...`` with exit status 2 (no
traceback unless ``--debug``); a failed verification exits with status 1, a failed
simulation with status 3.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from idapbc.cli import bench, design, export, importer, reproduce, robustness, simulate, sweep, verify
from idapbc.cli.options import ArgumentParser, HelpFormatter, report_error
from idapbc.errors import IDAPBCError

COMMANDS = (verify, simulate, reproduce, sweep, robustness, design, export, importer, bench)


def build_parser() -> ArgumentParser:
    from idapbc.core._jax import default_cache_dir
    from idapbc.core._version import __version__
    from idapbc.core.cache import artefact_dir

    parser = ArgumentParser(prog="idapbc", description=__doc__.split("\n\n")[0], formatter_class=HelpFormatter)
    parser.add_argument("--version", action="version",
                        version=f"idapbc {__version__} (JAX compilation cache: {default_cache_dir()}; "
                                f"artefact cache: {artefact_dir()})",
                        help="print the version and the cache directory, then exit")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True,
                                help="verify | simulate | reproduce | sweep | robustness | design | export | import | bench "
                                     "(see 'idapbc COMMAND --help')")
    for module in COMMANDS:
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, argument errors (already printed)
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    try:
        from idapbc.cli.options import configure_jax

        if getattr(args, "engine", "jax") == "jax":  # the C engine configures JAX only if it falls back
            configure_jax(args)
        return int(args.func(args) or 0)
    except IDAPBCError as exc:
        return report_error(exc, args.debug)
    except KeyboardInterrupt:
        print("idapbc: interrupted", file=sys.stderr)
        return 130


__all__ = ["main", "build_parser"]
