"""Shared pieces of the zoo design modules (cart_pole, pendubot, vtol): their ``ZOO_INFO`` and the
design class valid on a band of one coordinate only."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from idapbc.design.ida_pbc import IDAPBCDesign

#: Keys every ``ZOO_INFO`` has (tests/test_zoo.py checks the registry repeats them).
ZOO_KEYS = ("name", "title", "x0", "t1", "controllers", "source")


def zoo_info(name: str, title: str, x0: tuple, t1: float, controllers: tuple, source: str, **extra) -> dict:
    """A design module's ``ZOO_INFO``: what :mod:`idapbc.runs.zoo` registers for it (``extra``:
    ``uncertain``, ``controller_defaults``)."""
    if "ida-pbc" not in controllers or t1 <= 0:
        raise ValueError(f"zoo_info({name!r}): controllers must include ida-pbc and t1 must be > 0")
    return {"name": name, "title": title, "x0": tuple(x0), "t1": float(t1), "controllers": tuple(controllers),
            **extra, "source": source}


@dataclass(frozen=True)
class LocalDesign(IDAPBCDesign):
    """An IDA-PBC design valid on ``|q_i| < local_limit()`` for one coordinate ``i =
    LOCAL_INDEX``: verification samples that coordinate there, and :meth:`coordinate_box` (where
    Md > 0 is checked) narrows it."""

    LOCAL_INDEX: ClassVar[int] = 0

    def local_limit(self) -> float:  # pragma: no cover - every subclass overrides it
        raise NotImplementedError

    def sample_states(self, count: int, seed: int = 0, p_scale: float = 2.0) -> np.ndarray:
        X = super().sample_states(count, seed, p_scale)
        lim = self.local_limit()
        X[:, self.LOCAL_INDEX] = np.random.default_rng(seed + 1).uniform(-lim, lim, count)
        return X

    def coordinate_box(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = self.system.coordinate_box()
        lo, hi = lo.copy(), hi.copy()
        lim = self.local_limit()
        lo[self.LOCAL_INDEX], hi[self.LOCAL_INDEX] = -lim, lim
        return lo, hi
