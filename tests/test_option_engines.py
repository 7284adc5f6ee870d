"""Every option of ``idapbc simulate`` either applies on every engine or is refused with one line:
crossed with ``--engine jax`` and ``--engine c``, a run with the option must, on the C engine,
give what the JAX engine gives with it (the same realised scenario and, to the engines' agreement,
the same trajectory), or be refused in one line that names why.  An option the C engine dropped
silently would leave its run equal to the run without the option, and unequal to JAX's."""

import numpy as np
import pytest

from cli_helpers import main_json
from test_cli import _base_args

#: Options that pick the output or the route rather than the run (checked by their own tests).
ELSEWHERE = {"--scenario", "--out", "--json", "--strict", "--plant", "--engine"}
#: Agreement asked of the two engines here, relative to the trajectory's largest entry.  This test
#: looks for a dropped option, whose effect is orders of magnitude larger; the engines' agreement at
#: their own tolerance is tests/test_engine_c.py's subject.  A clipped input (--u-max) makes the field
#: non-smooth, and the engines' step sequences part at its kinks (1.5e-6 relative seen on a 3 s run).
RTOL_SCALE = 1e-4


def _run(args, engine, capsys):
    code, out = main_json(["simulate", *args, "--t1", "3", "--samples", "31", "--json", "--engine", engine])
    return code, out, capsys.readouterr().err.strip()


@pytest.mark.slow
def test_every_option_applies_on_both_engines_or_is_refused(capsys):
    from idapbc.cli import simulate as cmd
    from idapbc.native import toolchain

    if not toolchain.available():
        pytest.skip("no C compiler")
    refused, honoured = [], []
    for opt in cmd.options():
        if opt.flag in ELSEWHERE or not opt.example or opt.flag == "--t1":
            continue
        base = ["acrobot"] if opt.flag == "--controller" else _base_args(opt)
        with_opt = base + [opt.flag, *opt.example]
        code_j, jax, err_j = _run(with_opt, "jax", capsys)
        code_c, c, err_c = _run(with_opt, "c", capsys)
        if code_j == 2:  # refused where it does not apply (e.g. noise without a sample period): on both
            assert err_j.startswith("idapbc: error:") and err_j.count("\n") == 0, (opt.flag, err_j)
            assert code_c == 2 and err_c.startswith("idapbc: error:") and err_c.count("\n") == 0, (opt.flag, err_c)
            refused.append(opt.flag)
            continue
        assert jax is not None, (opt.flag, err_j)  # exit 3: a run whose verdict is 'failed'

        if code_c == 2:
            assert code_c == 2 and err_c.startswith("idapbc: error:") and err_c.count("\n") == 0, (opt.flag, err_c)
            refused.append(opt.flag)
            continue
        assert code_c == code_j and c["engine"].startswith("c"), (opt.flag, code_c, c["engine"])
        assert c["scenario"] == jax["scenario"], opt.flag
        assert c["outcome"]["verdict"] == jax["outcome"]["verdict"], opt.flag
        assert c["solver_status"] == jax["solver_status"], opt.flag
        if jax["outcome"]["verdict"] == "diverged" or jax["solver_status"] != "success":
            honoured.append(opt.flag)  # an unstable run amplifies rounding: the verdicts agree, not the states
            continue
        xj = np.array(jax["x"], dtype=float)
        np.testing.assert_allclose(np.array(c["x"], dtype=float), xj, rtol=0,
                                   atol=RTOL_SCALE * np.abs(xj).max(), err_msg=opt.flag)
        _, c_base, _ = _run(base, "c", capsys)
        if np.array(c_base["x"]).shape == np.array(c["x"]).shape and \
                np.allclose(np.array(c_base["x"], dtype=float), np.array(c["x"], dtype=float), atol=0, rtol=0):
            # the option changed nothing on C: then it must change nothing on JAX either
            _, jax_base, _ = _run(base, "jax", capsys)
            np.testing.assert_array_equal(np.array(jax_base["x"]), np.array(jax["x"]), err_msg=opt.flag)
        honoured.append(opt.flag)
    # what the C engine does not implement it says so: sampled data, noise and estimators
    assert {"--sample-period", "--estimator"} <= set(refused), refused
    assert {"--friction", "--x0", "--rtol", "--u-max", "--gamma"} <= set(honoured), honoured
