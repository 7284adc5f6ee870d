"""Scheduler strings, and a LocalCluster running tasks (skipped without the dask extra)."""

import pytest

from idapbc.errors import SweepError
from idapbc.runs.scheduler import map_unordered, parse_scheduler


@pytest.mark.parametrize("text,kind", [(None, "inprocess"), ("inprocess", "inprocess"), ("local:2", "local"),
                                       ("tcp://127.0.0.1:8786", "remote")])
def test_parse(text, kind):
    assert parse_scheduler(text).kind == kind


@pytest.mark.parametrize("text", ["local:0", "local:x", "local", "http://x", "cluster", "local:99999", "local:64",
                                  "inproc://x", "tls://127.0.0.1:8786", "tcp://host-without-port"])
def test_bad_scheduler_is_one_line_error(text):
    with pytest.raises(SweepError) as err:
        parse_scheduler(text)
    assert "\n" not in str(err.value)


def _square(i, offset):
    return i * i + offset


def test_in_process_order():
    assert list(map_unordered(parse_scheduler(None), _square, [3, 1, 2], 1)) == [(3, 10), (1, 2), (2, 5)]


def test_local_cluster_runs_every_task():
    pytest.importorskip("distributed")
    got = dict(map_unordered(parse_scheduler("local:2"), _square, range(6), 0))
    assert got == {i: i * i for i in range(6)}
