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


def run(capsys, argv):
    """``(exit status, stdout, stderr)`` of one in-process ``idapbc`` call (pytest's ``capsys``)."""
    code = main(list(argv))
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def run_json(capsys, argv):
    """The parsed JSON of one in-process ``idapbc`` call that must exit 0 (stderr shown otherwise)."""
    code, out, err = run(capsys, argv)
    assert code == 0, err
    return json.loads(out)
