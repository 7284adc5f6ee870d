"""Explicit JAX set-up: 64-bit floats, one CPU device per core (for sharded batches) and an
optional persistent compilation cache.

Nothing here runs at import: ``import idapbc`` leaves JAX's global configuration alone.  Call
:func:`configure` once, before any computation (the CLI does so first); numerics that need
64-bit floats call :func:`require_x64`, which says the one line to add when they are off.
"""

from __future__ import annotations

import os

from idapbc.errors import IDAPBCError, PrecisionError  # noqa: F401  (PrecisionError re-exported)

#: The CPU device count :func:`configure` requested (None: none requested).
CPU_DEVICES_REQUESTED: int | None = None


def _request_cpu_devices(count: int | None) -> int | None:
    """Ask XLA for ``count`` CPU devices (default one per core) so that shards of a batch run in
    parallel.

    Only possible before JAX initialises its backends; ``IDAPBC_CPU_DEVICES`` overrides the
    default count (``1`` disables the split) and an explicit ``jax_num_cpu_devices`` or
    ``--xla_force_host_platform_device_count`` is left alone.  Returns the count requested.
    """
    import jax

    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return None
    if getattr(jax.config, "jax_num_cpu_devices", -1) not in (-1, None):
        return None
    if count is None:
        env = os.environ.get("IDAPBC_CPU_DEVICES")
        try:
            count = int(env) if env else len(os.sched_getaffinity(0))
        except (ValueError, AttributeError):
            count = os.cpu_count() or 1
    count = max(1, min(int(count), 64))
    try:
        jax.config.update("jax_num_cpu_devices", count)
    except Exception:  # noqa: BLE001 - JAX has started its backends already (or has no such option)
        return None
    return count


def configure(x64: bool = True, cpu_devices: int | None | bool = None,
              persistent_cache: str | bool | None = None) -> dict:
    """Configure JAX for idapbc; call once, before any computation.

    x64: turn on 64-bit floats (matching residuals and energy monotonicity are checked to
        ~1e-9, which 32-bit floats cannot do).
    cpu_devices: CPU devices to request for sharded batches (default one per core, or
        ``$IDAPBC_CPU_DEVICES``; ``False`` requests none).  Ignored once JAX has started.
    persistent_cache: a directory for JAX's persistent compilation cache, ``True`` for the
        default one (:func:`enable_persistent_cache`), or None/False for none.

    Returns what was set: ``{"x64", "cpu_devices", "persistent_cache"}``.
    """
    global CPU_DEVICES_REQUESTED
    import jax

    jax.config.update("jax_enable_x64", bool(x64))
    devices = None if cpu_devices is False else _request_cpu_devices(
        None if cpu_devices in (None, True) else int(cpu_devices))
    if devices is not None:
        CPU_DEVICES_REQUESTED = devices
    cache = None
    if persistent_cache:
        cache = enable_persistent_cache(None if persistent_cache is True else str(persistent_cache))
    return {"x64": bool(x64), "cpu_devices": devices, "persistent_cache": cache}


def x64_enabled() -> bool:
    import jax

    return bool(jax.config.jax_enable_x64)  # type: ignore[attr-defined]  # option not in jax's Config stub


def require_x64(what: str = "this computation") -> None:
    """Raise :class:`PrecisionError` unless JAX uses 64-bit floats."""
    if not x64_enabled():
        raise PrecisionError(
            f"{what} needs 64-bit floats, but JAX runs with 32-bit floats; add `idapbc.configure()` "
            "(or `jax.config.update(\"jax_enable_x64\", True)`) before the first computation")


def default_cache_dir() -> str:
    return os.environ.get("IDAPBC_CACHE_DIR") or os.path.join(os.path.expanduser("~"), ".cache", "idapbc", "jax")


def enable_persistent_cache(directory: str | None = None) -> str:
    """Turn on JAX's persistent compilation cache so later processes skip XLA compilation.

    The directory defaults to ``$IDAPBC_CACHE_DIR`` or ``~/.cache/idapbc/jax``.
    Returns the directory used.
    """
    import jax

    directory = directory or default_cache_dir()
    os.makedirs(directory, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", directory)
    # Cache even quick compilations: our kernels are small but numerous.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    return directory
