"""What the subcommands share: output paths checked before any compute, JSON output."""

from __future__ import annotations

import json
import os

import numpy as np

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


def check_output_dir(path: str, what: str = "--out") -> str:
    if os.path.exists(path) and not os.path.isdir(path):
        raise CamobsInputError(f"{what} {path!r} exists and is not a folder")
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(parent):
        raise CamobsInputError(f"{what} {path!r}: the folder {parent!r} does not exist")
    return path


def json_safe(obj):
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        return json_safe(obj.item())
    return obj


def write_json(path: str, obj: dict) -> None:
    with open(path, "w") as fh:
        json.dump(json_safe(dict(obj, camobs_jax_version=__version__)), fh, indent=2)
