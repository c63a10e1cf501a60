"""mkdocs hooks: the pages that are generated, not written, so that they cannot go stale.

- ``<!-- generate: config-reference -->``: every config key, from the declarations
  (``camobs_jax._config.config_reference``, the table the README carries), then the
  sweep spec's ``[sweep]`` and ``[metrics]`` keys (``camobs_jax.sweeps._tables``);
- ``<!-- generate: cli-reference -->``: every subcommand's ``--help``, from the parser;
- ``<!-- generate: api-reference -->``: one mkdocstrings entry per public name, in the
  groups of ``camobs_jax._API`` (the names ``camobs_jax`` exports);
- the published figures (``paper_figs/*.png``, ``experiments/*.png``) are served under
  ``figures/`` without being copied into ``docs/``."""

from __future__ import annotations

import os
import pathlib

from mkdocs.structure.files import File

ROOT = pathlib.Path(__file__).resolve().parents[2]
FIGURE_DIRS = ("paper_figs", "experiments")


def on_files(files, config):
    for folder in FIGURE_DIRS:
        for png in sorted((ROOT / folder).glob("*.png")):
            files.append(File.generated(config, f"figures/{folder}/{png.name}", abs_src_path=str(png)))
    return files


def _config_reference() -> str:
    from camobs_jax._config import config_reference
    from camobs_jax.sweeps._tables import sweep_reference

    return "\n".join([config_reference(), *sweep_reference()])   # a sweep spec's own tables, last


def _cli_reference() -> str:
    os.environ["COLUMNS"] = "100"     # argparse wraps to the terminal: fix the width
    from camobs_jax.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    parts = ["## camobs-jax", "", "```text", parser.format_help().rstrip(), "```", ""]
    for name, p in sub.choices.items():
        parts += [f"## camobs-jax {name}", "", "```text", p.format_help().rstrip(), "```", ""]
    return "\n".join(parts)


# Headings for the groups of camobs_jax._API (module -> heading).
_GROUPS = {
    "_errors": "Errors and results", "_results": "Errors and results",
    "_camera": "Camera model (eqs 5-7, 13; lenses)", "_kinematics": "Kinematics (eqs 4, 9, 11)",
    "_regressor": "Regression (eqs 13-15)", "_motion": "Motion and intrinsics schedules (eqs 27, 29)",
    "_scene": "Scenario", "_simulate": "Scenario", "_measurements": "Measurements and recordings",
    "_recording": "Measurements and recordings", "_tracks": "Measurements and recordings",
    "_estimators": "Online estimators", "_scan_driver": "Drivers", "_diffrax_driver": "Drivers", "_rk4": "Drivers",
    "_batch": "Batch fits and the bound", "_crlb": "Batch fits and the bound", "_linear": "Batch fits and the bound",
    "_zoom": "Batch fits and the bound", "_config": "Runs, estimates, metrics and tuning",
    "_estimate": "Runs, estimates, metrics and tuning", "_metrics": "Runs, estimates, metrics and tuning",
    "_run": "Runs, estimates, metrics and tuning", "_tune": "Runs, estimates, metrics and tuning",
    "sweeps": "Sweeps",
}


def _api_reference() -> str:
    import camobs_jax

    parts, heading = [], None
    for module, names in camobs_jax._API.items():
        group = _GROUPS.get(module, module.strip("_").capitalize())
        if group != heading:
            parts += [f"## {group}", ""]
            heading = group
        for name in names:
            parts += [f"::: camobs_jax.{module}.{name}", ""]
    # The public faces scripts import (experiments and benchmarks use only these).
    parts += ["## Modules for scripts", ""]
    for module in ("pipeline", "paper"):
        parts += [f"::: camobs_jax.{module}", "    options:", "      members: false", ""]
    return "\n".join(parts)


_GENERATORS = {"config-reference": _config_reference, "cli-reference": _cli_reference,
               "api-reference": _api_reference}


def on_page_markdown(markdown, page, config, files):
    for key, make in _GENERATORS.items():
        marker = f"<!-- generate: {key} -->"
        if marker in markdown:
            markdown = markdown.replace(marker, make())
    return markdown
