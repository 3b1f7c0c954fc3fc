"""Progress on a terminal: one monotone bar, or a phase line, never in JSON or piped output.

A command that may take more than about two seconds shows one of them on
stderr, and only when both stdout and stderr are terminals and ``--json`` is
not given (:func:`progress_shown`): output read by a program stays clean.

* :func:`bar`: a rich bar fed with fractions through
  :class:`~multihop.certificate.ladder.Monotone` (never moves back), with the
  elapsed time; the library functions report into it through their
  ``progress=`` callables;
* :func:`phase`: a spinner with a line saying what runs, for a step that
  reports no fractions (``reproduce paper``, the worst-case search).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager

__all__ = ["bar", "phase", "progress_shown"]


def progress_shown(json_out: bool = False) -> bool:
    """Whether to draw progress: not ``--json``, and stdout and stderr are terminals."""
    return not json_out and sys.stdout.isatty() and sys.stderr.isatty()


@contextmanager
def bar(label: str, enabled: bool) -> Iterator[Callable[..., None]]:
    """A monotone progress bar on stderr; yields ``update(fraction, what="")``.

    ``what`` replaces the text after ``label`` (the step now running). With
    ``enabled`` false nothing is drawn and ``update`` does nothing.
    """
    from ..certificate.ladder import Monotone

    if not enabled:
        yield lambda _f, _what="": None
        return
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), TimeElapsedColumn(),
                  console=Console(stderr=True), transient=True) as prog:
        task = prog.add_task(label, total=1.0)
        mono = Monotone(lambda f: prog.update(task, completed=f))

        def update(fraction: float, what: str = "") -> None:
            if what:
                prog.update(task, description=f"{label}: {what}")
            mono(fraction)
        yield update
        mono.done()


@contextmanager
def phase(text: str, enabled: bool) -> Iterator[None]:
    """A spinner and ``text`` on stderr while the block runs (nothing if not enabled)."""
    if not enabled:
        yield
        return
    from rich.console import Console

    with Console(stderr=True).status(text):
        yield
