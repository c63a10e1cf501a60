"""What the subcommands share: output paths checked before any compute (writable, and
never one of the command's inputs), JSON output."""

from __future__ import annotations

import os
import re

from .. import _json
from .._errors import CamobsInputError
from .._version import __version__


def make_parent(path: str, what: str = "--out") -> str:
    """The folder ``path`` goes in, created with any missing folders above it (as
    ``mkdir -p``): every command's output may name folders that do not exist yet. A
    parent that is a file, or one that cannot be created, is refused by name."""
    parent = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(parent):
        return parent
    try:
        os.makedirs(parent, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        above = parent
        while not os.path.exists(above):
            above = os.path.dirname(above)
        raise CamobsInputError(f"{what} {path!r}: {above!r} is a file, not a folder") from None
    except OSError as err:
        raise CamobsInputError(f"{what} {path!r}: cannot create the folder {parent!r} ({err.strerror})") from None
    return parent


def check_output_file(path: str, what: str = "--out") -> str:
    """Fail now, not after the compute, if ``path`` cannot be written as a file (its
    missing folders are created: :func:`make_parent`)."""
    if os.path.isdir(path):
        raise CamobsInputError(f"{what} {path!r} is a folder; give a file name")
    parent = make_parent(path, what)
    if not os.access(parent, os.W_OK):
        raise CamobsInputError(f"{what} {path!r}: the folder {parent!r} is not writable")
    return path


def same_file(a, b) -> bool:
    """Whether paths ``a`` and ``b`` name one file: the same path once symlinks and
    ``..`` are resolved, or (both existing) the same inode, as hard links are."""
    a, b = os.fspath(a), os.fspath(b)
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:   # one of them does not exist (yet)
        return False


def check_not_input(out, *inputs, what: str = "--out", writes=None) -> None:
    """Refuse, before any compute, an output that is, or resolves to, one of ``inputs``
    (the same path, a symlink to it, a hard link of it); ``None`` inputs are skipped.

    With ``writes`` (file names), ``out`` is a folder the command writes those files
    into, and each of them is checked: ``tune DIR/tuned.toml --out DIR`` would replace
    its own input."""
    out = os.fspath(out)
    for inp in inputs:
        if inp is None:
            continue
        inp = os.fspath(inp)
        if same_file(out, inp):
            how = "" if os.path.abspath(out) == os.path.abspath(inp) else " (the same file through a link)"
            raise CamobsInputError(f"{what} {out!r} is the input {inp!r}{how}: writing it would destroy the "
                                   "input; give another output path")
        for name in writes or ():
            target = os.path.join(out, name)
            if same_file(target, inp):
                raise CamobsInputError(f"{what} {out!r} would overwrite the input {inp!r} (the command writes "
                                       f"{name} there); give another output folder, or copy the input elsewhere")


def check_output_dir(path: str, what: str = "--out") -> str:
    """An output folder: not a file; the folders above it are created (:func:`make_parent`),
    the folder itself by the command that fills it."""
    if os.path.exists(path) and not os.path.isdir(path):
        raise CamobsInputError(f"{what} {path!r} exists and is not a folder")
    make_parent(path, what)
    return path


# A library argument in a message: ``name=``, ``name=True``, ``name=value`` or ``name='value'``.
_ARGUMENT = re.compile(r"\b([a-z][a-z0-9_]*)=(?:'([^']*)'|(True)\b|([A-Za-z0-9_.+-]+))?")


def flag_words(message: str, parser, renames: dict | None = None) -> str:
    """A library error in the command's words: the library names its arguments
    (``pixel_std=``, ``method='batch'``, ``square_pixels=True``), the command line its
    flags (``--pixel-std``, ``--method batch``, ``--square-pixels``). The flag of an
    argument is the parser's option with that ``dest``, or ``renames[name]`` where the
    two differ (``initial_readout`` is ``--readout``); other words are left alone."""
    flags = {a.dest: a.option_strings[0] for a in parser._actions
             if a.option_strings and a.option_strings[0].startswith("--")}
    flags.update(renames or {})

    def word(m):
        flag = flags.get(m.group(1))
        if flag is None:
            return m.group(0)
        value = m.group(2) if m.group(2) is not None else m.group(4)
        return flag if value is None else f"{flag} {value}"

    return _ARGUMENT.sub(word, message)


def write_json(path: str, obj: dict) -> None:
    """A command's JSON output (``_json.write_json``: non-finite numbers as null,
    written whole), stamped with the version that wrote it and in the order built."""
    _json.write_json(path, dict(obj, camobs_jax_version=__version__), indent=2, sort_keys=False)
