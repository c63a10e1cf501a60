"""Ahead-of-time programs for the command line: ``jax.export`` kept on disk.

JAX's persistent cache skips XLA's compilation but not Python's tracing and lowering,
which for the batch fit (optimistix Levenberg-Marquardt) cost more than the
compilation. A job run through :func:`exported_call` is traced once per input shape
and option set, exported to StableHLO and written beside the compilation cache; a
later process deserialises it and calls it (its compilation then hits the persistent
cache). The file name hashes the package's source, its version and JAX's, the input
shapes and the static options, so a changed program is never reused."""

from __future__ import annotations

import functools
import hashlib
import os
import pathlib
import re

import jax
import numpy as np

from ._version import __version__


@functools.cache
def _source_hash() -> str:
    h = hashlib.sha256()
    root = pathlib.Path(__file__).resolve().parent
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _folder() -> pathlib.Path | None:
    """Beside the persistent compilation cache, when one is on (the command line
    turns it on; library calls that did not get plain ``jax.jit``)."""
    base = jax.config.jax_compilation_cache_dir
    return None if not base else pathlib.Path(base).parent / "aot"


def exported_call(name: str, fn, args: tuple, static: dict):
    """``jax.jit(fn)(*args)``, through an exported program cached on disk when the
    cache is on. ``fn`` takes arrays only (``static`` is what else it depends on) and
    returns a tuple, list or dict of arrays."""
    folder = _folder()
    if folder is None:
        return jax.jit(fn)(*args)
    args = tuple(np.asarray(a) for a in args)
    sig = repr([(a.shape, str(a.dtype)) for a in args]) + repr(sorted(static.items()))
    key = hashlib.sha256(f"{__version__}|{jax.__version__}|{_source_hash()}|{name}|{sig}".encode()).hexdigest()[:24]
    path = folder / f"{name}-{key}.jaxexport"
    exported = None
    if path.is_file():
        try:
            exported = jax.export.deserialize(bytearray(path.read_bytes()))
        except Exception:   # a damaged or foreign file: export again
            exported = None
    if exported is None:
        specs = [jax.ShapeDtypeStruct(a.shape, a.dtype) for a in args]
        jitted = jax.jit(fn)
        # LAPACK custom calls carry no cross-version guarantee; the file is keyed by
        # the JAX version, so none is needed.
        targets = sorted(set(re.findall(r"custom_call @(\w+)", jitted.lower(*specs).as_text())))
        checks = [jax.export.DisabledSafetyCheck.custom_call(t) for t in targets]
        exported = jax.export.export(jitted, disabled_checks=checks)(*specs)
        try:
            folder.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
            tmp.write_bytes(exported.serialize())
            os.replace(tmp, path)
        except OSError:
            pass   # a read-only cache: run without keeping it
    return exported.call(*args)


def exported_module_call(name: str, fn, modules: tuple, arrays: tuple = (), static: dict | None = None):
    """:func:`exported_call` of ``fn(*modules, *arrays)`` where ``modules`` are pytrees
    (``eqx.Module``s: recordings, estimators) with static fields: their array leaves
    are the program's inputs, and their static parts (the tree, the non-array
    fields, printed) join ``static`` in the program's key, so two estimators that
    differ in a static option never share a program."""
    import equinox as eqx

    parts = [eqx.partition(m, eqx.is_array) for m in modules]
    leaves, defs = zip(*(jax.tree_util.tree_flatten(dyn) for dyn, _ in parts)) if parts else ((), ())
    sizes = [len(x) for x in leaves]
    flat = tuple(a for x in leaves for a in x)

    def call(*args):
        mods, i = [], 0
        for (_, stat), tdef, n in zip(parts, defs, sizes):
            mods.append(eqx.combine(jax.tree_util.tree_unflatten(tdef, args[i:i + n]), stat))
            i += n
        return fn(*mods, *args[i:])

    key = {**(static or {}), "modules": repr([(str(d), repr(st)) for d, (_, st) in zip(defs, parts)])}
    return exported_call(name, call, flat + tuple(arrays), key)
