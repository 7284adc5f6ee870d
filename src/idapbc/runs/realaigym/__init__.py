"""The RealAIGym double-pendulum benchmark: its scores and its simulation protocol.

The rules are those of the DFKI double-pendulum benchmark
(``github.com/dfki-ric-underactuated-lab/double_pendulum``), read from its scoring and
simulation code:

* :mod:`idapbc.runs.realaigym.scores`: the criteria and the v1, v2, v3 and robustness scores of a
  recorded trajectory (NumPy only);
* :mod:`idapbc.runs.realaigym.protocol`: the nominal v2, robustness v2 and v3 protocols as frozen
  dataclasses, run on :mod:`idapbc.runs.realaigym.harness`, a fixed-step RK4 harness with the benchmark simulator's zero-order hold,
  noise, delay, motor-response and perturbation steps, for any ``controller(x, t) -> u`` and
  plant ``f(x, u) -> dx/dt``.

``docs/realaigym-notes.md`` records each rule with its source file and where the benchmark's
pages and its code disagree.
"""

from . import scores
from .scores import Criteria, criteria, score_v1, score_v2, score_v3

__all__ = ["scores", "Criteria", "criteria", "score_v1", "score_v2", "score_v3"]
