"""Helpers shared by the test modules that drive the CLI in process."""

import contextlib
import io
import json

from idapbc.cli import main


def main_json(argv):
    """``(exit status, parsed JSON on stdout or None)`` of one in-process ``idapbc`` call."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(argv)
    out = buf.getvalue()
    return rc, (json.loads(out) if out.strip() else None)
