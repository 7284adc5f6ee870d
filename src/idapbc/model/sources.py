"""Where a run's system comes from: a registered name, a TOML model file or a MuJoCo MJCF file.

The file helpers a :class:`idapbc.Scenario` uses to tell them apart, to hash a model file's bytes
(a scenario records the hash and refuses a changed file) and to load an MJCF file once per content.
"""

from __future__ import annotations

import hashlib
import os

from idapbc.errors import SimulationInputError


def is_model_file(system: str) -> bool:
    """Whether ``system`` names a model file (TOML or MJCF) rather than a registered system."""
    return system.endswith((".toml", ".xml")) or os.path.sep in system


def is_mjcf(system: str) -> bool:
    """Whether ``system`` names a MuJoCo MJCF file (``.xml``)."""
    return system.endswith(".xml")


_MJCF: dict = {}


def load_mjcf_cached(path: str, digest: str):
    """The MuJoCo model of an MJCF file in the paper's Acrobot form (one load per content hash).

    Only two-link chains actuated at the elbow have a design in the library (§6.1,
    :func:`idapbc.model.plants.mujoco.as_acrobot`); anything else is refused naming what is missing.
    """
    key = (os.path.abspath(path), digest)
    if key not in _MJCF:
        try:
            from idapbc.model.plants.mujoco import as_acrobot, load_mjcf
        except ImportError:  # pragma: no cover - the extra is missing
            raise SimulationInputError(f"system: {path} is an MJCF file, which needs MuJoCo: "
                                       "pip install 'idapbc[mujoco]'") from None
        _MJCF[key] = as_acrobot(load_mjcf(path))
    return _MJCF[key]


def file_hash(path: str) -> str:
    """sha256 of a file's bytes (hex).  Only a regular file of at most 16 MiB is read: a FIFO, a
    device (/dev/zero) or a directory is refused before anything is read, so nothing blocks."""
    from idapbc.core.fileio import read_input_file

    return hashlib.sha256(read_input_file(path, limit=16 * 2 ** 20, what="system", error=SimulationInputError,
                                          noun="model file")).hexdigest()
