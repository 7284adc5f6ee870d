"""A design that holds on a declared coordinate box (Md(q) designs of the Acosta route and the fitted
numeric ones): sampled and checked there."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from idapbc.design.ida_pbc import IDAPBCDesign
from idapbc.errors import DesignError


@dataclass(frozen=True)
class BoxedDesign(IDAPBCDesign):
    """An IDA-PBC design valid on a coordinate box only: ``box`` is one ``(lo, hi)`` pair per
    coordinate (empty: the system's box).  :meth:`verify` samples states and checks Md > 0 there."""

    box: tuple = ()

    def __post_init__(self):
        super().__post_init__()
        if not self.box:
            return
        try:
            box = tuple((float(lo), float(hi)) for lo, hi in self.box)
        except (TypeError, ValueError):
            raise DesignError("box must be one (lo, hi) pair of numbers per coordinate") from None
        if len(box) != self.system.n:
            raise DesignError(f"box must have {self.system.n} (lo, hi) pairs, got {len(box)}")
        for (lo, hi), qe, q in zip(box, self.q_e, self.system.q):
            if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
                raise DesignError(f"box for {q}: need finite lo < hi, got ({lo}, {hi})")
            if not lo < qe < hi:
                raise DesignError(f"box for {q}: q_e = {qe} must lie inside ({lo}, {hi})")
        object.__setattr__(self, "box", box)

    def coordinate_box(self) -> tuple[np.ndarray, np.ndarray]:
        if not self.box:
            return super().coordinate_box()
        return np.array([b[0] for b in self.box]), np.array([b[1] for b in self.box])

    def sample_states(self, count: int, seed: int = 0, p_scale: float = 2.0) -> np.ndarray:
        X = super().sample_states(count, seed, p_scale)
        if self.box:
            lo, hi = self.coordinate_box()
            X[:, :self.system.n] = np.random.default_rng(seed + 1).uniform(lo, hi, (count, self.system.n))
        return X
