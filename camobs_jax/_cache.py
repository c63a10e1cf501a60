"""JAX's persistent compilation cache, on for the Python API and the command line
alike (``import camobs_jax`` calls :func:`enable_default_cache`): a repeated call on
same-shaped data loads its compiled programs instead of compiling them again.

The folder is ``$CAMOBS_JAX_CACHE_DIR`` if set (``off`` disables the cache), else
``$XDG_CACHE_HOME/camobs-jax/jax`` (``~/.cache/camobs-jax/jax``). A folder the user
has already given JAX itself (``jax_compilation_cache_dir``, e.g. by
``$JAX_COMPILATION_CACHE_DIR``) wins, and ``jax_enable_compilation_cache = False``
is left alone."""

from __future__ import annotations

import os
import pathlib

ENV = "CAMOBS_JAX_CACHE_DIR"


def cache_dir() -> pathlib.Path | None:
    value = os.environ.get(ENV)
    if value is not None:
        return None if value.strip().lower() in ("", "off", "none", "0") else pathlib.Path(value).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return pathlib.Path(base) / "camobs-jax" / "jax"


def enable_compilation_cache(path=None) -> pathlib.Path | None:
    """Point JAX's persistent cache at ``path`` (default :func:`cache_dir`), caching
    every program however fast it compiled. Returns the folder, or None when off."""
    import jax

    folder = pathlib.Path(path) if path is not None else cache_dir()
    if folder is None:
        return None
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None   # a read-only home: run without the cache rather than fail
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return folder


def enable_default_cache() -> pathlib.Path | None:
    """What ``import camobs_jax`` does: :func:`enable_compilation_cache` unless the user
    has set up JAX's cache (or turned it off) before. Compiles nothing, so a later
    ``jax.config.update("jax_compilation_cache_dir", ...)`` before the first compile
    still takes effect."""
    import jax

    if jax.config.jax_compilation_cache_dir is not None or not jax.config.jax_enable_compilation_cache:
        return None
    return enable_compilation_cache()
