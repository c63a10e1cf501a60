"""What the subcommands share: output paths checked before any compute (writable, and
never one of the command's inputs), JSON output."""

from __future__ import annotations

import os

from .. import _json
from .._errors import CamobsInputError
from .._version import __version__


def check_output_file(path: str, what: str = "--out") -> str:
    """Fail now, not after the compute, if ``path`` cannot be written as a file."""
    if os.path.isdir(path):
        raise CamobsInputError(f"{what} {path!r} is a folder; give a file name")
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(parent):
        raise CamobsInputError(f"{what} {path!r}: the folder {parent!r} does not exist")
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
    if os.path.exists(path) and not os.path.isdir(path):
        raise CamobsInputError(f"{what} {path!r} exists and is not a folder")
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(parent):
        raise CamobsInputError(f"{what} {path!r}: the folder {parent!r} does not exist")
    return path


def write_json(path: str, obj: dict) -> None:
    """A command's JSON output (``_json.write_json``: non-finite numbers as null,
    written whole), stamped with the version that wrote it and in the order built."""
    _json.write_json(path, dict(obj, camobs_jax_version=__version__), indent=2, sort_keys=False)
