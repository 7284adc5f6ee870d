"""Dask sweeps: chunks as tasks on a LocalCluster give results bit-identical to in process."""

import os

import numpy as np
import pytest

from idapbc.cli import main

pytest.importorskip("distributed")

ARGS = ["sweep", "acrobot", "--controller", "ida-pbc", "--param", "friction=0:4", "--n", "400", "--seed", "5",
        "--t1", "2", "--chunk-size", "100", "--no-progress", "--no-cache"]


def _results(directory):
    with np.load(os.path.join(directory, "results.npz")) as z:
        return {k: z[k] for k in z.files}


def _in_process_and_on_a_cluster(tmp_path, args) -> str:
    """Run ``args`` in process and with ``--scheduler local:2``; assert the results are byte-identical;
    return the Dask sweep's directory."""
    a, b = str(tmp_path / "inprocess"), str(tmp_path / "dask")
    assert main(args + ["--out", a]) == 0
    assert main(args + ["--scheduler", "local:2", "--out", b]) == 0
    ra, rb = _results(a), _results(b)
    assert sorted(ra) == sorted(rb) and ra["codes"].size == 400
    for k in ra:
        assert ra[k].dtype == rb[k].dtype and ra[k].shape == rb[k].shape, k
        assert ra[k].tobytes() == rb[k].tobytes(), f"{k} differs between the in-process and the Dask sweep"
    return b


def test_local_cluster_is_bit_identical_to_in_process(tmp_path):
    b = _in_process_and_on_a_cluster(tmp_path, ARGS)
    # the workers computed every chunk in other processes (one log line per chunk, written by the client)
    log = open(os.path.join(b, "chunks.log")).read().splitlines()
    assert len(log) == 4


def test_worker_task_matches_compute_chunk(tmp_path):
    """The task function, given plain data only, rebuilds the sweep and returns the same chunk."""
    from idapbc.cli import build_parser
    from idapbc.cli.options import ArgumentParser  # noqa: F401  (the parser below builds the args)
    from idapbc.cli.sweep import build_spec
    from idapbc.runs.sweep import _WORKER_MEMO, compute_chunk, compute_chunk_task
    from idapbc.runs.sweep_spec import sample_inputs, spec_from_dict

    args = build_parser().parse_args(ARGS[:-2] + ["--out", str(tmp_path)])
    spec, ctx = build_spec(args)
    assert spec_from_dict(spec.to_dict()).digest() == spec.digest()
    _WORKER_MEMO.clear()
    got = compute_chunk_task(3, spec.to_dict())
    want = compute_chunk(spec, ctx, 3, *sample_inputs(spec, ctx))
    assert sorted(got) == sorted(want)
    for k in want:
        assert np.asarray(got[k]).tobytes() == np.asarray(want[k]).tobytes(), k
    assert list(_WORKER_MEMO) == [spec.digest()]   # the rebuilt context is kept for the next chunk


def test_bad_scheduler_is_one_line_error(tmp_path, capsys):
    assert main(ARGS + ["--scheduler", "local:zero", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "scheduler" in err[0] and "local:N" in err[0]


def test_c_engine_on_a_local_cluster_is_bit_identical_to_in_process(tmp_path):
    """--engine c with --scheduler local:2: each task carries the C plan; the workers' chunks are
    byte-identical to the in-process C sweep's."""
    from idapbc.native import toolchain

    if toolchain.compiler() is None:
        pytest.skip("no C compiler")
    b = _in_process_and_on_a_cluster(tmp_path, [a for a in ARGS if a != "--no-cache"] + ["--engine", "c"])
    import json

    assert json.load(open(os.path.join(b, "manifest.json")))["engine"] in ("c", "c-simd4", "c-simd8")
    assert len(open(os.path.join(b, "chunks.log")).read().splitlines()) == 4
