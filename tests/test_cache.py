"""The persistent compilation cache is on for the Python API (``import camobs_jax``),
in the documented folder, and a user's own JAX setting wins over it. Each case is a
fresh interpreter: the cache is configured once per process."""

import json
import os
import subprocess
import sys

import pytest

# Prints the folder JAX will use, then compiles one tiny program (what a script does).
_PROBE = ("import json, jax, jax.numpy as jnp, camobs_jax; "
          "folder = jax.config.jax_compilation_cache_dir; "
          "jax.jit(lambda x: jnp.sin(x) * 3.0)(jnp.arange(5.0)).block_until_ready(); "
          "print(json.dumps([folder, jax.config.jax_persistent_cache_min_compile_time_secs]))")


def _probe(tmp_path, **env):
    base = {k: v for k, v in os.environ.items()
            if k not in ("CAMOBS_JAX_CACHE_DIR", "JAX_COMPILATION_CACHE_DIR", "XDG_CACHE_HOME")}
    base["XDG_CACHE_HOME"] = str(tmp_path / "xdg")     # never the user's ~/.cache
    r = subprocess.run([sys.executable, "-c", _PROBE], env={**base, **env}, capture_output=True, text=True,
                       check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def _entries(folder):
    return sorted(p.name for p in folder.iterdir()) if folder.exists() else []


def test_import_enables_the_cache_in_the_documented_folder(tmp_path):
    folder, min_time = _probe(tmp_path, CAMOBS_JAX_CACHE_DIR=str(tmp_path / "mine"))
    assert folder == str(tmp_path / "mine") and min_time == 0.0
    assert any(name.startswith("jit_") for name in _entries(tmp_path / "mine"))   # the program was written
    # the default: $XDG_CACHE_HOME/camobs-jax/jax
    folder, _ = _probe(tmp_path)
    assert folder == str(tmp_path / "xdg" / "camobs-jax" / "jax")
    assert _entries(tmp_path / "xdg" / "camobs-jax" / "jax")


@pytest.mark.parametrize("off", ["off", "OFF", "none", "0"])
def test_off_disables_it(tmp_path, off):
    folder, min_time = _probe(tmp_path, CAMOBS_JAX_CACHE_DIR=off)
    assert folder is None and min_time == 1.0       # JAX's own default left alone
    assert not (tmp_path / "xdg").exists()


def test_a_folder_given_to_jax_wins(tmp_path):
    folder, min_time = _probe(tmp_path, CAMOBS_JAX_CACHE_DIR=str(tmp_path / "ours"),
                              JAX_COMPILATION_CACHE_DIR=str(tmp_path / "theirs"))
    assert folder == str(tmp_path / "theirs") and min_time == 1.0
    assert not (tmp_path / "ours").exists()


def test_jax_cache_switched_off_stays_off(tmp_path):
    folder, _ = _probe(tmp_path, CAMOBS_JAX_CACHE_DIR=str(tmp_path / "ours"), JAX_ENABLE_COMPILATION_CACHE="0")
    assert folder is None and not (tmp_path / "ours").exists()
