"""Griffe extension: the reStructuredText bits of the docstrings, as Markdown.

The package's numpydoc docstrings use Sphinx cross-reference roles
(``:class:`~multihop.model.Scenario```, ``:func:`simulate```) and the
literal-block marker ``::``. mkdocstrings reads docstrings as Markdown, so
without this extension both appear verbatim. Each role becomes inline code of
its target, shortened to the last component when the target starts with ``~``
(as Sphinx does); an explicit title (``:func:`the loader <load_scenario>```)
is kept as the text. A line ending in ``::`` ends in ``:`` (the indented
block after it is a code block in Markdown too).
"""

from __future__ import annotations

import re
from typing import Any

import griffe

_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|attr|data|obj|exc|const):`([^`]+)`")
_LITERAL = re.compile(r"(?<=\S)::[ \t]*$", re.MULTILINE)


def _replace(m: re.Match[str]) -> str:
    target = m.group(1).strip()
    titled = re.fullmatch(r"(.+?)\s*<([^>]+)>", target)
    if titled:
        return f"`{titled.group(1)}`"
    if target.startswith("~"):
        target = target[1:].rsplit(".", 1)[-1]
    return f"`{target}`"


def plain_roles(text: str) -> str:
    r"""Replace every Sphinx role in ``text`` by inline code, and ``::`` markers by ``:``.

    Examples
    --------
    >>> plain_roles("see :class:`~multihop.model.Scenario` and :func:`simulate`")
    'see `Scenario` and `simulate`'
    >>> plain_roles("The flat API::\n\n    x = 1")
    'The flat API:\n\n    x = 1'
    """
    return _LITERAL.sub(":", _ROLE.sub(_replace, text))


class SphinxRoles(griffe.Extension):
    """Rewrite the docstring of every object as it is loaded."""

    def on_instance(self, *, obj: griffe.Object, **kwargs: Any) -> None:
        if obj.docstring is not None:
            obj.docstring.value = plain_roles(obj.docstring.value)
