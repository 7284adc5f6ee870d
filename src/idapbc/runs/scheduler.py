"""Where a sweep's chunks run: in this process (the default), or on a Dask cluster.

``scheduler`` strings:

* ``None`` or ``"inprocess"``: chunks run one after another in this process;
* ``"local:N"``: an embedded :class:`distributed.LocalCluster` with N single-threaded worker
  processes, started and stopped around the sweep;
* ``"tcp://HOST:PORT"``: an existing Dask scheduler (``tls://`` needs credentials idapbc does
  not take, ``inproc://`` exists only inside one process: both are refused).

Chunks are tasks.  Each task receives only plain data (the sweep's serialised description and
the chunk index), rebuilds what it needs, and returns the chunk's arrays to the client, which
writes them into the same resumable, checksummed chunk store as an in-process sweep.  The
workers therefore need no shared storage.  A task whose worker dies is rerun by Dask on another
worker (up to ``retries`` times); a killed client is resumed with ``--resume`` from the chunks
already written.  Requires the optional extra ``idapbc[dask]``.
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

from idapbc.errors import SweepError

_LOCAL = re.compile(r"^local:(\d+)$")
_REMOTE = re.compile(r"^tcp://[^\s/:]+:\d{1,5}$")
_OTHER = re.compile(r"^(tls|inproc|ucx|ws|wss)://")


@dataclass(frozen=True)
class Scheduler:
    """A parsed scheduler choice: ``kind`` is ``inprocess``, ``local`` or ``remote``."""

    kind: str
    workers: int = 0
    address: str = ""

    @property
    def distributed(self) -> bool:
        return self.kind != "inprocess"

    def describe(self) -> str:
        if self.kind == "local":
            return f"local Dask cluster, {self.workers} workers"
        if self.kind == "remote":
            return f"Dask scheduler at {self.address}"
        return "in process"


def parse_scheduler(text: str | None) -> Scheduler:
    """Parse a scheduler string (see the module docstring); one-line :class:`SweepError` otherwise."""
    if text is None or text in ("", "inprocess"):
        return Scheduler("inprocess")
    if not isinstance(text, str):
        raise SweepError(f"scheduler must be a string such as 'local:2' or 'tcp://host:8786', got {text!r}")
    m = _LOCAL.match(text)
    if m:
        import os

        n, cores = int(m.group(1)), os.cpu_count() or 1
        if not 1 <= n <= 2 * cores:
            raise SweepError(f"scheduler local:N needs 1 <= N <= {2 * cores} workers on this machine ({cores} cores; "
                             f"each worker holds its own compiled loop), got {n}")
        return Scheduler("local", workers=n)
    if _REMOTE.match(text):
        return Scheduler("remote", address=text)
    if _OTHER.match(text):
        raise SweepError(f"scheduler {text!r}: only tcp://HOST:PORT schedulers are supported (tls:// needs "
                         "credentials idapbc does not take, inproc:// lives in one process); use local:N or a "
                         "tcp:// address, e.g. through an SSH tunnel")
    raise SweepError(f"scheduler {text!r} not understood; use 'inprocess', 'local:N' or 'tcp://HOST:PORT'")


def _require_distributed():
    try:
        import distributed
    except ImportError:
        raise SweepError("a Dask scheduler needs the optional extra: pip install 'idapbc[dask]'") from None
    return distributed


@contextlib.contextmanager
def client(scheduler: Scheduler) -> Iterator[Any]:
    """A ``distributed.Client`` for ``scheduler`` (a LocalCluster is closed on exit)."""
    distributed = _require_distributed()
    if scheduler.kind == "local":
        cluster = distributed.LocalCluster(n_workers=scheduler.workers, threads_per_worker=1, processes=True,
                                           dashboard_address=None, host="127.0.0.1")
        try:
            with distributed.Client(cluster) as c:
                yield c
        finally:
            cluster.close()
    elif scheduler.kind == "remote":
        try:
            c = distributed.Client(scheduler.address, timeout="30s")
        except OSError as exc:
            raise SweepError(f"cannot reach the Dask scheduler at {scheduler.address}: {exc}") from None
        with c:
            yield c
    else:
        raise SweepError("an in-process sweep has no Dask client")


def map_unordered(scheduler: Scheduler, fn: Callable[..., Any], items: Iterable[Any], *args: Any,
                  retries: int = 2) -> Iterator[tuple[Any, Any]]:
    """``(item, fn(item, *args))`` for every item, in completion order.

    In process the items run in order; on Dask each is one task (pure=False: a rerun after a
    failure recomputes rather than reusing a lost result).
    """
    items = list(items)
    if not scheduler.distributed:
        for item in items:
            yield item, fn(item, *args)
        return
    distributed = _require_distributed()
    with client(scheduler) as c:
        futures = {c.submit(fn, item, *args, pure=False, retries=retries): item for item in items}
        for fut in distributed.as_completed(futures):
            yield futures[fut], fut.result()
