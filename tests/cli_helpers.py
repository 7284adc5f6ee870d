"""Helpers shared by the test modules that drive the CLI in process."""

import contextlib
import io
import json
import os
import re
from pathlib import Path

import idapbc
from idapbc.cli import main

#: The shipped Acrobot model file (the paper's parameters, its design and simulation tables).
ACROBOT_TOML = Path(idapbc.__file__).parent / "data" / "acrobot.toml"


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


@contextlib.contextmanager
def cache_dir_env(path):
    """``IDAPBC_CACHE_DIR`` set to ``path`` within the block (for module-scoped fixtures, which
    cannot use ``monkeypatch``); the previous value, or its absence, is restored."""
    old = os.environ.get("IDAPBC_CACHE_DIR")
    os.environ["IDAPBC_CACHE_DIR"] = str(path)
    try:
        yield path
    finally:
        if old is None:
            os.environ.pop("IDAPBC_CACHE_DIR", None)
        else:
            os.environ["IDAPBC_CACHE_DIR"] = old


def model_only(tmp_path, name, **values) -> Path:
    """The shipped Acrobot file without its [design] and [simulation], with other parameter values."""
    text = ACROBOT_TOML.read_text().split("[design]")[0]
    for k, v in values.items():
        text, n = re.subn(rf"(\[parameters\.{k}\]\nvalue = )[0-9.]+", rf"\g<1>{v}", text)
        assert n == 1
    path = tmp_path / name
    path.write_text(text)
    return path
