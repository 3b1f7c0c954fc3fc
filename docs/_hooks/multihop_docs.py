"""MkDocs hooks of the multihop documentation (``hooks:`` in ``mkdocs.yml``).

The pages are plain Markdown that read the same on the forge: their command
outputs, numbers, figures and the command-line reference are committed,
regenerated from the program by ``python docs/_hooks/regen.py`` and checked by
the tests. The build adds ``tutorial.md``: the text and code of
``examples/tutorial.ipynb``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from mkdocs.structure.files import File, Files

ROOT = Path(__file__).resolve().parents[2]
NOTEBOOK = ROOT / "examples" / "tutorial.ipynb"


def on_config(config: Any) -> Any:
    """Anchor ``pymdownx.snippets`` at the repository root.

    It reads its ``base_path`` relative to the working folder; an absolute one
    lets ``mkdocs build -f PATH/mkdocs.yml`` work from anywhere.
    """
    snippets = config["mdx_configs"].get("pymdownx.snippets")
    if snippets is not None:
        snippets["base_path"] = [str(ROOT)]
    return config


def notebook_page(path: Path = NOTEBOOK) -> str:
    """The tutorial notebook as a page: its Markdown cells, and its code cells as code."""
    nb = json.loads(path.read_text(encoding="utf-8"))
    rel = path.relative_to(ROOT).as_posix()
    note = [
        "!!! note \"A notebook\"",
        f"    This page is the text and code of `{rel}`, without outputs. Run it with",
        f"    `jupyter lab {rel}` (or any notebook client) to see the tables and figures.",
        "",
    ]
    out: list[str] = []
    for k, cell in enumerate(nb["cells"]):
        src = "".join(cell["source"]) if isinstance(cell["source"], list) else cell["source"]
        if cell["cell_type"] == "markdown":
            out += [src, ""]
        elif cell["cell_type"] == "code" and src.strip():
            out += ["```python", src.rstrip(), "```", ""]
        if k == 0:  # after the title cell
            out += note
    return "\n".join(out)


def on_files(files: Files, config: Any) -> Files:
    """Add the generated page ``tutorial.md``."""
    files.append(File.generated(config, "tutorial.md", content=notebook_page()))
    return files
