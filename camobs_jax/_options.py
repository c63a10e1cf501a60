"""Typed option tables: frozen dataclasses declared once, parsed and validated in one pass.

Configs (``_config.py``) and estimator options (``_estimators/*``) are subclasses of
:class:`Options` whose fields are declared with :func:`option`. From the
declarations alone this module

- parses a TOML table into a frozen instance (:func:`parse_options`), with one
  message format for every fault, ``[table] key: problem``;
- selects variants of a :class:`Variants` field by a key (discriminated unions:
  ``[noise] kind``, ``[motion] profile``, ``[observer] gains`` ...);
- lists the fields that may be traced (:func:`value_paths`), and replaces any of
  them, by dotted key, with a traced value (:func:`with_values`): what sweeps vmap over;
- writes an instance back as a TOML-like document (:func:`as_doc`).

An estimator declares each of its fields once, with :func:`param` (bounds, unit and
doc as field metadata); its option table takes those keys with :func:`keys_of` (or
one key under another name with :func:`key_like`) instead of declaring them again,
and :func:`check_bounds` is the one check of a declared value, on the host (an error
naming the key and its bound) and under ``jit`` (a boolean, no Python branch).

Why plain dataclasses and not pydantic or msgspec: the checks here are few and
mostly cross-field (a gain list of 2N-2 values, a ramp that stops after it starts),
the messages must name the TOML table and key, traced values must pass through
unvalidated, and the import must stay cheap for the command line."""

from __future__ import annotations

import dataclasses
import re
import sys
import types
import typing
from collections.abc import Callable, Mapping
from typing import Any, ClassVar

import numpy as np

from ._errors import CamobsInputError, did_you_mean

MISSING = dataclasses.MISSING


def fail(where: str, key: str | None, message: str):
    """Raise the one input error, ``[table] key: message``."""
    head = f"[{where}] " if where else ""
    raise CamobsInputError(f"{head}{key}: {message}" if key else f"{head}{message}".strip())


def option(default: Any = MISSING, *, doc: str = "", lo=None, lo_open: bool = False, hi=None,
           hi_open: bool = False, shape: tuple | None = None, choices: tuple | None = None,
           traced: bool = True, unit: str = "", why: str = "") -> Any:
    """Declare one key: its default (``MISSING``: required), its bounds (``lo``/``hi``,
    inclusive unless ``*_open``), the shape of an array value (``None`` or a name for
    a free dimension), the choices of a string, and whether it may be traced (a sweep
    value axis; shape-determining keys, such as counts, are not)."""
    meta = dict(doc=doc, lo=lo, lo_open=lo_open, hi=hi, hi_open=hi_open, shape=shape, choices=choices,
                traced=traced, unit=unit, why=why)
    if isinstance(default, (list, dict, np.ndarray)):
        value = default
        return dataclasses.field(default_factory=lambda: np.array(value, float) if not isinstance(value, dict)
                                 else dict(value), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


@dataclasses.dataclass(frozen=True)
class Variants:
    """A field holding one of several :class:`Options` classes, selected by the value
    of ``tag`` in the table (each class declares its value as ``TAG``). ``default``
    is the tag when the key is absent; ``implied(table)`` may name it instead (e.g.
    explicit gains when ``k_param`` is given); ``select(table)`` replaces the tag key
    altogether (a scene is explicit when it has ``points``). With ``flatten`` the
    variant's keys live in the parent table, else in a sub-table."""

    tag: str | None
    classes: tuple[type, ...]
    default: str | None = None
    implied: Callable[[dict], str | None] | None = None
    select: Callable[[dict], str] | None = None
    flatten: bool = False
    aliases: tuple[tuple[str, str], ...] = ()   # (old name, tag) pairs still accepted
    renamed: tuple[tuple[str, str], ...] = ()   # (old name, tag) pairs refused, naming the new tag

    def by_tag(self) -> dict[str, type]:
        return {c.TAG: c for c in self.classes}

    def choose(self, table: dict, where: str) -> type:
        tags = self.by_tag()
        if self.select is not None:
            return tags[self.select(table, where)]
        tag = table.get(self.tag) if self.tag else None
        if tag is None and self.implied is not None:
            tag = self.implied(table)
        if tag is None:
            tag = self.default
        tag = dict(self.aliases).get(tag, tag)
        if tag is None:
            fail(where, self.tag, f"is required (one of {', '.join(map(repr, tags))})")
        if tag in dict(self.renamed):
            # an old name that now means something else elsewhere: refused, never aliased
            fail(where, self.tag, f"must be one of {', '.join(map(repr, tags))}, got {tag!r}"
                 f" (did you mean {dict(self.renamed)[tag]!r}? {tag!r} is its old name)")
        if tag not in tags:
            fail(where, self.tag, f"must be one of {', '.join(map(repr, tags))}, got {tag!r}"
                 + did_you_mean(tag, tags))
        return tags[tag]


def variants(spec: Variants, default: Any = MISSING, *, doc: str = "") -> Any:
    """Declare a :class:`Variants` field."""
    meta = dict(doc=doc, variants=spec, traced=False)
    return dataclasses.field(default=default, metadata=meta)


# --- estimator fields: declared once, on the estimator, and read by its option table ---

def param(default: Any = MISSING, *, shape: tuple = (), static: bool = False, key: bool | dict = True,
          doc: str = "", lo=None, lo_open: bool = False, hi=None, hi_open: bool = False, unit: str = "",
          why: str = "", converter: Callable | None = None) -> Any:
    """Declare one field of an estimator (an ``eqx.Module``) with its bounds, unit and doc
    as metadata: the estimator checks it with :func:`check_bounds` (on construction and
    under ``jit``) and its shape against ``shape`` (a shape, or a tuple of the shapes it
    may have; a name such as ``"N"`` or ``"2N-2"`` is a count of tracks). Arrays are
    converted to float64 arrays (``converter``); ``static`` fields (counts, switches,
    times that decide code paths) are Python values.

    ``key``: whether the field is a key of the estimator's option table (:func:`keys_of`),
    and how that key differs from the field (a dict of ``default``, ``shape``, ``doc``);
    the key takes the first of the shapes."""
    import equinox as eqx

    shapes = shape if shape and isinstance(shape[0], tuple) else (shape,)
    meta = dict(doc=doc, lo=lo, lo_open=lo_open, hi=hi, hi_open=hi_open, unit=unit, why=why,
                shapes=None if static else shapes, key=key)
    if static:
        return eqx.field(static=True, default=default, metadata=dict(param=meta))
    if converter is None:
        import jax.numpy as jnp

        def converter(x):
            return jnp.asarray(x, dtype=float)

    return eqx.field(default=default, converter=converter, metadata=dict(param=meta))


@dataclasses.dataclass(frozen=True)
class _Keys:
    """A marker in an option table's body: keys of ``estimator`` go here (see :func:`table`)."""

    estimator: type
    names: tuple[str, ...] = ()          # () : every key not yet in the table
    like: str | None = None              # one key declared like this field, under the marker's name
    overrides: tuple = ()


def keys_of(estimator: type, *names: str) -> Any:
    """In an option table's body: the keys of ``estimator`` declared by :func:`param`
    (``names``, or every key the table does not have yet), here, in the estimator's order."""
    return _Keys(estimator, names)


def key_like(estimator: type, name: str, **overrides) -> Any:
    """In an option table's body: a key declared like ``estimator``'s field ``name`` (its
    bounds and unit) with ``overrides`` (``default``, ``shape``, ``doc``), under the name
    it is assigned to (e.g. a per-track form of a scalar field)."""
    return _Keys(estimator, (name,), like=name, overrides=tuple(overrides.items()))


def _key_field(estimator: type, name: str, overrides: dict, mark: bool):
    """(type hint, dataclass field) of the option key made from ``estimator``'s field ``name``."""
    f = estimator.__dataclass_fields__[name]
    meta = f.metadata["param"]
    spec = {} if meta["key"] is True else dict(meta["key"])
    spec.update(overrides)
    default = spec.get("default", f.default)
    if meta["shapes"] is None:                                # static: a Python value
        base = type(f.default)
        shape = None
    else:
        shape = spec.get("shape", meta["shapes"][0])
        base = float if shape == () else np.ndarray
        shape = None if shape == () else shape
    if isinstance(default, tuple):
        default = list(default)
    field = option(default, doc=spec.get("doc", meta["doc"]), lo=meta["lo"], lo_open=meta["lo_open"],
                   hi=meta["hi"], hi_open=meta["hi_open"], shape=shape, traced=meta["shapes"] is not None,
                   unit=meta["unit"], why=meta["why"])
    if mark:   # the estimator's field of the same name: ``EstimatorOptions.estimator_values``
        field.metadata = types.MappingProxyType(dict(field.metadata, of=estimator))
    return (base | None if default is None else base), field


def _resolve_keys(cls) -> None:
    """Replace the :class:`_Keys` markers of ``cls``'s body by annotated fields, in place,
    keeping the body's order (``__dict__`` keeps definition order, annotations do not
    record where a marker stands)."""
    own = dict(cls.__dict__.get("__annotations__", {}))
    markers = [(n, v) for n, v in cls.__dict__.items() if isinstance(v, _Keys)]
    if not markers:
        return
    ann = {}
    for attr, value in list(cls.__dict__.items()):
        if not isinstance(value, _Keys):
            if attr in own:
                ann[attr] = own[attr]
            continue
        delattr(cls, attr)
        if value.like is not None:
            pairs = [(attr, value.like)]
        else:
            taken = set(own) | set(ann) | {n for _, m in markers if m.like is None for n in m.names}
            keys = [f.name for f in dataclasses.fields(value.estimator)
                    if f.metadata.get("param", {}).get("key", False) is not False]
            pairs = [(n, n) for n in (value.names or [k for k in keys if k not in taken])]
        for new, name in pairs:
            ann[new], field = _key_field(value.estimator, name, dict(value.overrides), mark=value.like is None)
            setattr(cls, new, field)
    ann.update({n: a for n, a in own.items() if n not in ann})
    cls.__annotations__ = ann


def table(cls):
    """Class decorator for an option table: a frozen dataclass registered as a JAX
    pytree whose leaves are its numeric and array values (so configs pass through
    ``jit``/``vmap``); keys declared ``traced=False`` with scalar or string values are
    static (they decide shapes and code paths). Markers of :func:`keys_of` and
    :func:`key_like` in the class body become fields where they stand."""
    _resolve_keys(cls)
    cls = dataclasses.dataclass(frozen=True, kw_only=True)(cls)
    hints = _hints(cls)
    data, meta = [], []
    for f in dataclasses.fields(cls):
        base, _ = _base_type(hints[f.name])
        static = (not f.metadata.get("traced", True) and f.metadata.get("variants") is None
                  and base in (int, float, str, bool))
        (meta if static else data).append(f.name)
    _register(cls, tuple(data), tuple(meta))
    return cls


def _register(cls, data: tuple, meta: tuple) -> None:
    """A pytree node per table class. Not ``jax.tree_util.register_dataclass``: in
    jax 0.10.2 its tree definitions of two classes with the same fields compare equal
    (tested), so ``filter_jit`` reused one gain design's compiled run for another."""
    import jax

    def unflatten(aux, children):
        obj = object.__new__(cls)   # no __init__: leaves may be tracers or placeholders
        for name, value in zip(data, children):
            object.__setattr__(obj, name, value)
        for name, value in zip(meta, aux):
            object.__setattr__(obj, name, value)
        return obj

    jax.tree_util.register_pytree_with_keys(
        cls,
        lambda obj: ([(jax.tree_util.GetAttrKey(n), getattr(obj, n)) for n in data],
                     tuple(getattr(obj, n) for n in meta)),
        unflatten,
        lambda obj: ([getattr(obj, n) for n in data], tuple(getattr(obj, n) for n in meta)))


class Options:
    """Base of every option table (subclasses are decorated with :func:`table`).

    ``TAG`` is the variant's value of its selecting key; :meth:`check` runs the
    cross-field checks after parsing (``where`` names the table)."""

    TAG: ClassVar[str | None] = None

    @classmethod
    def check_table(cls, table: dict, where: str) -> None:
        """Checks on which keys were given (e.g. two keys that exclude each other)."""

    def check(self, where: str) -> None:
        """Cross-field checks on the parsed values."""

    def inactive(self) -> set[str]:
        """Keys that have no effect with the other values (not sweepable then)."""
        return set()

    def build(self, *args):
        """What the table describes (a motion, a noise model, a scene's points, an
        estimator): each kind of a variant table implements it."""
        raise NotImplementedError(f"{type(self).__name__} ({self.TAG!r}) has no build(): not a kind the pipeline "
                                  "knows")


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _hints(cls) -> dict:
    """The field types of ``cls`` (``typing.get_type_hints``, which returns nothing for
    classes marked ``@no_type_check``, as option tables are for jaxtyping's hook)."""
    hints = {}
    for klass in reversed(cls.__mro__):
        ns = vars(sys.modules[klass.__module__]) if klass.__module__ in sys.modules else {}
        for name, ann in klass.__dict__.get("__annotations__", {}).items():
            hints[name] = eval(ann, dict(ns), dict(vars(klass))) if isinstance(ann, str) else ann
    return hints


def _base_type(hint):
    """``X | None`` -> (X, True); else (hint, False)."""
    args = typing.get_args(hint)
    if args and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        return (rest[0] if len(rest) == 1 else typing.Union[tuple(rest)]), True
    return hint, False


def _table_keys(cls) -> set[str]:
    keys = set()
    for f in dataclasses.fields(cls):
        spec = f.metadata.get("variants")
        if spec is not None and spec.flatten:
            if spec.tag:
                keys.add(spec.tag)
            for c in spec.classes:
                keys |= _table_keys(c)
        else:
            keys.add(f.name)
    return keys


def _number(value, where, key, meta, integer: bool):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (integer and not isinstance(value, int)):
        fail(where, key, f"must be {'an integer' if integer else 'a number'}, got {value!r}")
    if not np.isfinite(value):
        fail(where, key, f"must be finite, got {value!r}")
    _bounds(np.asarray(value, float), where, key, meta)
    return int(value) if integer else float(value)


def _bounds(a, where, key, meta, what="must be"):
    check_bounds(a, meta, f"[{where}] {key}:" if where else f"{key}:", what=what)


def _traced(x) -> bool:
    """Whether ``x`` is a JAX tracer (without importing JAX: no tracer exists before it is)."""
    jax = sys.modules.get("jax")
    return jax is not None and isinstance(x, jax.core.Tracer)


def _bound_tests(meta):
    """(test(xp, a) -> bool array, what it requires) for the bounds declared in ``meta``."""
    lo, hi = meta.get("lo"), meta.get("hi")
    unit = f" {meta['unit']}" if meta.get("unit") else ""
    out = [(lambda xp, a: xp.isfinite(a), "finite")]
    if lo is not None:
        out.append((lambda xp, a: a > lo, f"> {lo:g}{unit}") if meta.get("lo_open")
                   else (lambda xp, a: a >= lo, f">= {lo:g}{unit}"))
    if hi is not None:
        out.append((lambda xp, a: a < hi, f"< {hi:g}{unit}") if meta.get("hi_open")
                   else (lambda xp, a: a <= hi, f"<= {hi:g}{unit}"))
    return out


def check_bounds(value, meta: Mapping, label: str, *, what: str = "must be"):
    """The one check of a declared value (an :func:`option` or :func:`param`): finite and
    within ``meta``'s bounds. A concrete value that is not raises ``CamobsInputError``
    ``"{label} must be > 0 px, got 0 (why)"``; a traced one gives the boolean (a scalar
    array), with no Python branch on it, for ``RESULTS.invalid_input``. Concrete: True."""
    if _traced(value):
        import jax.numpy as jnp

        a = jnp.asarray(value)
        return jnp.all(jnp.stack([jnp.all(test(jnp, a)) for test, _ in _bound_tests(meta)]))
    a = np.asarray(value, float)
    why = f" ({meta['why']})" if meta.get("why") else ""
    for test, bound in _bound_tests(meta):
        if not np.all(test(np, a)):
            raise CamobsInputError(f"{label} {what} {bound}, got {_show(a)}{why if bound != 'finite' else ''}")
    return True


def require(ok, message) -> Any:
    """A check beyond bounds (symmetry, definiteness ...) for both paths: a concrete false
    ``ok`` raises ``CamobsInputError(message())`` (``message``: a string or a function
    giving it, evaluated only then); a traced ``ok`` is returned as it is. Concrete: True."""
    if _traced(ok):
        return ok
    if not bool(np.all(np.asarray(ok))):
        raise CamobsInputError(message() if callable(message) else message)
    return True


def _show(a):
    a = np.asarray(a)
    return f"{a.item():g}" if a.ndim == 0 else str(a.tolist())


def _array(value, where, key, meta):
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        fail(where, key, f"must be numeric, got {value!r}")
    shape = meta.get("shape")
    if shape is not None:
        ok = a.ndim == len(shape) and all(isinstance(s, str) or s is None or s == n for s, n in zip(shape, a.shape))
        if not ok:
            want = " x ".join(str(s) for s in shape)
            fail(where, key, f"must have shape ({want}), got {a.shape if a.ndim else 'a scalar'}")
    if not np.all(np.isfinite(a)):
        fail(where, key, "has non-finite values")
    _bounds(a, where, key, meta, what="values must be")
    return a


def _coerce(hint, value, where, key, meta):
    base, _ = _base_type(hint)
    if base is float:
        return _number(value, where, key, meta, integer=False)
    if base is int:
        return _number(value, where, key, meta, integer=True)
    if base is bool:
        if not isinstance(value, bool):
            fail(where, key, f"must be true or false, got {value!r}")
        return value
    if base is str:
        if not isinstance(value, str):
            fail(where, key, f"must be a string, got {value!r}")
        choices = meta.get("choices")
        if choices and value not in choices:
            fail(where, key, f"must be one of {', '.join(map(repr, choices))}, got {value!r}"
                 + did_you_mean(value, choices))
        return value
    if base is np.ndarray:
        return _array(value, where, key, meta)
    if isinstance(base, type) and issubclass(base, Options):
        if not isinstance(value, dict):
            fail(where, key, "must be a table")
        return parse_options(base, value, _join(where, key))
    raise TypeError(f"unsupported option type {hint!r} for {key}")  # pragma: no cover - declarations


def parse_options(cls: type, table: dict, where: str):
    """Parse and validate ``table`` into ``cls`` (every key checked; unknown keys are
    errors that list the allowed ones)."""
    if not isinstance(table, dict):
        fail(where, None, "must be a table")
    hints = _hints(cls)
    cls.check_table(table, where)
    values, consumed = {}, set()
    flat_chosen = {}
    for f in dataclasses.fields(cls):
        spec = f.metadata.get("variants")
        if spec is not None:
            if spec.flatten:
                chosen = spec.choose(table, where)
                keys = _table_keys(chosen)
                sub = {k: v for k, v in table.items() if k in keys}
                values[f.name] = parse_options(chosen, sub, where)
                consumed |= keys | ({spec.tag} if spec.tag else set())
                flat_chosen[f.name] = (spec, chosen)
            elif f.name in table or f.default is MISSING:
                sub = table.get(f.name, {})
                if not isinstance(sub, dict):
                    fail(where, f.name, "must be a table")
                chosen = spec.choose(sub, _join(where, f.name))
                values[f.name] = parse_options(chosen, {k: v for k, v in sub.items() if k != spec.tag},
                                               _join(where, f.name))
                consumed.add(f.name)
            continue
        if f.name in table:
            values[f.name] = _coerce(hints[f.name], table[f.name], where, f.name, f.metadata)
            consumed.add(f.name)
        elif f.default is MISSING and f.default_factory is MISSING:
            # A misspelt key reads as the key it was meant to be: name the typo first.
            typo = [k for k in table if k not in hints and did_you_mean(k, [f.name])]
            if typo:
                fail(where, typo[0], f"unknown key{did_you_mean(typo[0], [f.name])}")
            fail(where, None, f"is missing required key '{f.name}'")
    unknown = sorted(set(table) - consumed)
    if unknown:
        others = []
        for spec, chosen in flat_chosen.values():
            foreign = [k for k in unknown if any(k in _table_keys(c) for c in spec.classes if c is not chosen)]
            if foreign:
                others.append(f"{', '.join(foreign)}: not a key of {spec.tag} = {chosen.TAG!r} (its keys: "
                              f"{', '.join(sorted(_table_keys(chosen)))})")
        if others:
            fail(where, None, "; ".join(others))
        allowed = set(_table_keys(cls))
        for spec, chosen in flat_chosen.values():
            allowed = (allowed - set().union(*(_table_keys(c) for c in spec.classes))) | _table_keys(chosen)
        allowed = sorted(allowed)
        what = f" for {cls.TAG!r}" if cls.TAG else ""
        hint = "".join(did_you_mean(k, allowed) for k in unknown[:1])
        fail(where, ", ".join(unknown), f"unknown key{'s' if len(unknown) > 1 else ''}{what}{hint} "
                                        f"(allowed: {', '.join(allowed)})")
    obj = cls(**values)
    obj.check(where)
    return obj


# --- paths: dotted keys as in TOML, with [j] for one element of an array ---

_PATH = re.compile(r"^([A-Za-z_][A-Za-z_0-9]*)(?:\[(\d+)\])?$")


def _split(path: str):
    out = []
    for part in path.split("."):
        m = _PATH.match(part)
        if not m:
            raise KeyError(path)
        out.append((m.group(1), None if m.group(2) is None else int(m.group(2))))
    return out


def _owner(obj, name: str):
    """The object holding field ``name``: ``obj`` itself or a flattened variant."""
    if not dataclasses.is_dataclass(obj):
        return None
    names = {f.name for f in dataclasses.fields(obj)}
    if name in names:
        return obj
    for f in dataclasses.fields(obj):
        spec = f.metadata.get("variants")
        if spec is not None and spec.flatten:
            hit = _owner(getattr(obj, f.name), name)
            if hit is not None:
                return hit
    return None


def field_of(obj, path: str):
    """``(dataclass field, current value)`` at ``path``, or None if it does not exist."""
    try:
        parts = _split(path)
    except KeyError:
        return None
    cur = obj
    for i, (name, idx) in enumerate(parts):
        owner = _owner(cur, name)
        if owner is None:
            return None
        f = next(f for f in dataclasses.fields(owner) if f.name == name)
        val = getattr(owner, name)
        if idx is not None:
            shape = np.shape(val)
            if len(shape) != 1 or idx >= shape[0]:
                return None
            val = val[idx]
        if i == len(parts) - 1:
            return f, val
        cur = val
    return None  # pragma: no cover


def with_values(obj, values: dict):
    """A copy of ``obj`` with the fields at the dotted keys of ``values`` replaced
    (values may be traced; nothing is validated: parse the spec first)."""
    for path, value in values.items():
        obj = _set(obj, _split(path), value, path)
    return obj


def _set(obj, parts, value, path):
    (name, idx), rest = parts[0], parts[1:]
    if not dataclasses.is_dataclass(obj):
        raise KeyError(f"{path}: no such key")
    if name in {f.name for f in dataclasses.fields(obj)}:
        cur = getattr(obj, name)
        if rest:
            new = _set(cur, rest, value, path)
        elif idx is not None:
            import jax.numpy as jnp

            new = jnp.asarray(cur, float).at[idx].set(value)
        else:
            new = value
        return dataclasses.replace(obj, **{name: new})
    for f in dataclasses.fields(obj):
        spec = f.metadata.get("variants")
        if spec is not None and spec.flatten and _owner(getattr(obj, f.name), name) is not None:
            return dataclasses.replace(obj, **{f.name: _set(getattr(obj, f.name), parts, value, path)})
    raise KeyError(f"{path}: no such key")


def value_paths(obj, prefix: str = "") -> dict[str, dict]:
    """Every traceable numeric key of ``obj`` (dotted, as in TOML) -> its field metadata;
    a 1-D array also yields one key per element (``key[j]``)."""
    out = {}
    hints = _hints(type(obj))
    off = obj.inactive()
    for f in dataclasses.fields(obj):
        if f.name in off:
            continue
        val = getattr(obj, f.name)
        spec = f.metadata.get("variants")
        if spec is not None:
            out.update(value_paths(val, prefix if spec.flatten else f"{prefix}{f.name}."))
            continue
        base, _ = _base_type(hints[f.name])
        if isinstance(base, type) and issubclass(base, Options):
            if val is not None:
                out.update(value_paths(val, f"{prefix}{f.name}."))
            continue
        if not f.metadata.get("traced", True) or val is None or base not in (float, int, np.ndarray):
            continue
        out[prefix + f.name] = dict(f.metadata, integer=base is int)
        if base is np.ndarray and np.ndim(val) == 1:
            for j in range(np.shape(val)[0]):
                out[f"{prefix}{f.name}[{j}]"] = dict(f.metadata, integer=False, element=True)
    return out


def check_value(meta: dict, value, name: str):
    """Validate one sweep value for a key listed by :func:`value_paths`."""
    where = f"sweep axis {name!r}"
    if meta.get("shape") is not None and not meta.get("element"):
        return _array(value, "sweep.axes", name, meta).tolist()
    if meta.get("integer"):
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**31:
            raise CamobsInputError(f"{where}: values must be integers in [0, 2^31), got {value!r}")
        return value
    return _number(value, "sweep.axes", name, meta, integer=False)


def as_doc(obj) -> dict:
    """The options as a TOML-like document (tags included, arrays as lists)."""
    out = {}
    for f in dataclasses.fields(obj):
        val = getattr(obj, f.name)
        spec = f.metadata.get("variants")
        if spec is not None:
            sub = as_doc(val)
            if spec.tag:
                sub = {spec.tag: type(val).TAG, **sub}
            if spec.flatten:
                out.update(sub)
            else:
                out[f.name] = sub
        elif val is None:
            continue
        elif dataclasses.is_dataclass(val):
            out[f.name] = as_doc(val)
        elif isinstance(val, np.ndarray) or hasattr(val, "shape"):
            out[f.name] = np.asarray(val).tolist()
        else:
            out[f.name] = val
    return out
