"""A griffe extension: the package's docstrings are written in reST (Sphinx roles,
``double backticks``); mkdocstrings renders Markdown. Rewrite the few reST forms used
here into Markdown before rendering, so that the docstrings stay as they are."""

from __future__ import annotations

import re

import griffe

_ROLE = re.compile(r":(?:class|func|meth|mod|data|attr|obj|exc|const|math):`(~?)([^`]+)`")
_LINKLIKE = re.compile(r"\[([^\]\n]*)\]\(")      # "[fx, fy, u0, v0](t)" is math, not a link


def _role(m: re.Match) -> str:
    target = m.group(2)
    return f"`{target.rsplit('.', 1)[-1]}`" if m.group(1) else f"`{target}`"


def markdown_of(text: str) -> str:
    text = _ROLE.sub(_role, text)
    text = text.replace("``", "`")
    return _LINKLIKE.sub(lambda m: f"&#91;{m.group(1)}&#93;(", text)


class RestToMarkdown(griffe.Extension):
    def on_package(self, *, pkg, **kwargs) -> None:
        seen = set()

        def walk(obj):
            if id(obj) in seen or obj.is_alias:
                return
            seen.add(id(obj))
            if obj.docstring is not None:
                obj.docstring.value = markdown_of(obj.docstring.value)
            for member in obj.members.values():
                walk(member)

        walk(pkg)
