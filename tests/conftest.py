import os

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import idapbc  # noqa: E402

# The library changes no global state at import; the tests want 64-bit floats and one CPU
# device per core (sharded batches), as the CLI configures them.
idapbc.configure()


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", default=False, help="run tests marked slow")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--runslow"):
        return
    skip = pytest.mark.skip(reason="slow: run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def acrobot_design():
    from idapbc.design.acrobot import acrobot_design as make

    return make()


@pytest.fixture(scope="session")
def disk_design():
    from idapbc.design.disk_on_disk import disk_on_disk_design as make

    return make()


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def reproduced(tmp_path_factory):
    """One ``idapbc reproduce all --quick`` run shared by the report tests and the browser test."""
    import contextlib
    import io

    from idapbc.cli import main

    out = tmp_path_factory.mktemp("reproduce")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["reproduce", "all", "--out", str(out), "--quick"]) == 0
    (out / "stdout.txt").write_text(buf.getvalue())
    return out
