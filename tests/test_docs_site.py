"""The documentation site (issue 19, item 8): `mkdocs build --strict` succeeds (any
warning fails it: a broken link or anchor, a docstring mkdocstrings cannot render),
and the generated pages carry what they are generated from. The build takes ~6 s;
mkdocs is in the test extra (``docs``), and the test is skipped where it is missing."""

import importlib.util
import os
import pathlib
import re
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(
    any(importlib.util.find_spec(m) is None for m in ("mkdocs", "material", "mkdocstrings_handlers")),
    reason="mkdocs, mkdocs-material or mkdocstrings[python] is not installed (pip install -e '.[docs]')")


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    out = tmp_path_factory.mktemp("site")
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1", JAX_PLATFORMS="cpu")
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(out)], cwd=ROOT,
                       env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, f"mkdocs build --strict failed:\n{r.stdout[-3000:]}\n{r.stderr[-5000:]}"
    assert "WARNING" not in r.stderr, r.stderr[-5000:]
    return out


def _text(path: pathlib.Path) -> str:
    return re.sub(r"<[^>]+>", "", path.read_text())


def test_every_page_of_the_nav_is_built(site):
    nav = re.findall(r":\s*([\w/.-]+\.md)\s*$", (ROOT / "mkdocs.yml").read_text(), flags=re.M)
    assert len(nav) >= 15
    for page in nav:
        html = site / (page[:-3] + "/index.html" if page != "index.md" else "index.html")
        assert html.is_file(), page


def test_generated_references_are_the_code(site):
    from camobs_jax import _API
    from camobs_jax.cli import build_parser

    api = (site / "reference" / "api" / "index.html").read_text()
    for module, names in _API.items():
        for name in names:
            assert f'id="camobs_jax.{module}.{name}"' in api, f"{module}.{name} missing from the API reference"
    cli = _text(site / "reference" / "cli" / "index.html")
    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    for name in sub.choices:
        assert f"camobs-jax {name}" in cli and f"usage: camobs-jax {name}" in cli, name
    config = (site / "reference" / "config" / "index.html").read_text()
    assert config.count("<tr>") > 60 and "<code>[observer]</code>" in config
    from camobs_jax._config import config_reference

    rows = [ln.split("|")[1:3] for ln in config_reference().splitlines()[2:] if ln.startswith("|")]
    text = _text(site / "reference" / "config" / "index.html")
    for table, key in rows:   # every declared key is on the page, under its table
        assert key.strip().strip("`") in text and table.strip().strip("`") in text, (table, key)


def test_figures_are_served_and_no_page_cites_what_is_not_in_the_repository(site):
    results = (site / "results" / "index.html").read_text()
    shown = re.findall(r'src="(\.\./figures/[^"]+\.png)"', results)
    assert len(shown) >= 10
    for src in shown:
        assert (site / "results" / src).resolve().is_file(), src
    for md in (ROOT / "docs").rglob("*.md"):
        assert "shared/" not in md.read_text(), md


def test_the_readme_is_short_and_links_to_pages_that_exist():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 150
    assert "source .venv/bin/activate" in readme
    for link in re.findall(r"\]\((docs/[^)#]+\.md)", readme):
        assert (ROOT / link).is_file(), link
