"""The one JSON writer (issue 19, item 4): ``_json.jsonable`` and ``_json.write_json``
serve the command line's outputs and a sweep's files alike."""

import json
import os
import stat

import jax.numpy as jnp
import numpy as np
import pytest

from camobs_jax._json import jsonable, write_atomic, write_json
from camobs_jax.cli import _io


def test_jsonable_turns_arrays_and_non_finite_numbers_into_json_values():
    got = jsonable({"a": np.float64("nan"), "b": (np.inf, -np.inf, 1.5, np.int32(3)), "c": jnp.arange(3.0),
                    "d": np.bool_(True), 7: [np.array([[1, 2]])], "e": "text", "f": None})
    assert got == {"a": None, "b": [None, None, 1.5, 3], "c": [0.0, 1.0, 2.0], "d": True, "7": [[[1, 2]]],
                   "e": "text", "f": None}
    assert type(got["b"][3]) is int and type(got["c"][0]) is float and type(got["d"]) is bool
    json.dumps(got, allow_nan=False)   # strict JSON: no NaN token left


def test_write_json_is_strict_whole_and_readable(tmp_path):
    path = tmp_path / "sub" / "x.json"
    write_json(path, {"z": float("nan"), "a": np.arange(2)})
    assert path.read_text() == '{\n "a": [\n  0,\n  1\n ],\n "z": null\n}'
    assert json.loads(path.read_text()) == {"a": [0, 1], "z": None}
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask     # as open(path, "w") would make it
    with pytest.raises(TypeError):
        write_json(path, {"bad": object()})
    def torn(f):
        f.write(b'{"half": ')
        raise OSError(28, "No space left on device")

    with pytest.raises(OSError, match="No space"):
        write_atomic(path, torn)
    assert json.loads(path.read_text()) == {"a": [0, 1], "z": None}  # the old file, not a torn one
    assert sorted(p.name for p in path.parent.iterdir()) == ["x.json"]  # no temporary file left


def test_the_cli_writer_stamps_the_version_and_keeps_the_order(tmp_path):
    from camobs_jax import __version__

    path = tmp_path / "RESULT.json"
    _io.write_json(str(path), {"status": "successful", "fx_std": float("inf"), "fx": 700.0})
    doc = json.loads(path.read_text())
    assert list(doc) == ["status", "fx_std", "fx", "camobs_jax_version"]
    assert doc["fx_std"] is None and doc["camobs_jax_version"] == __version__
