"""The tutorial notebook ``examples/tutorial.ipynb`` runs from top to bottom.

Executed with nbclient in a fresh kernel (the interpreter running the tests),
from the ``examples/`` folder, with a time limit per cell. The committed file
keeps no outputs, so that its diffs show only what a person wrote.
"""

from __future__ import annotations

from pathlib import Path

import pytest

NOTEBOOK = Path(__file__).resolve().parents[1] / "examples" / "tutorial.ipynb"
CELL_TIMEOUT = 120  # seconds; the whole notebook takes about 10 s


def _read():
    nbformat = pytest.importorskip("nbformat", reason="nbformat is not installed")
    return nbformat, nbformat.read(NOTEBOOK, as_version=4)


def test_committed_notebook_is_valid_and_has_no_outputs() -> None:
    nbformat, nb = _read()
    nbformat.validate(nb)
    for k, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            hint = (f"cell {k} of {NOTEBOOK.name} has outputs; clear them before committing"
                    " (jupyter nbconvert --clear-output --inplace examples/tutorial.ipynb)")
            assert cell.outputs == [], hint
            assert cell.execution_count is None, hint


@pytest.mark.integration
@pytest.mark.slow
def test_tutorial_runs(monkeypatch) -> None:
    _, nb = _read()
    nbclient = pytest.importorskip("nbclient", reason="nbclient is not installed")
    pytest.importorskip("ipykernel", reason="ipykernel is not installed (the notebook's kernel)")
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "1")
    # the kernel must draw inline; MPLBACKEND=Agg (as CI sets it) would swallow the figures
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    client = nbclient.NotebookClient(
        nb, timeout=CELL_TIMEOUT, kernel_name="python3",
        resources={"metadata": {"path": str(NOTEBOOK.parent)}})
    client.execute()  # raises CellExecutionError, with the traceback, if a cell fails
    text = "\n".join(out.get("text", "") for cell in nb.cells if cell.cell_type == "code"
                     for out in cell.outputs if out.output_type == "stream")
    assert "best achievable rate: 4.0" in text
    assert "met: True" in text
    assert "D: hop 3, from C" in text          # the hop structure printed for the graph
    images = sum("image/png" in out.get("data", {}) for cell in nb.cells
                 if cell.cell_type == "code" for out in cell.outputs)
    assert images >= 5                          # graph, network, errors, estimates, noisy
