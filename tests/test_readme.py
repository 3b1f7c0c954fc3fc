"""The README: its two first commands, and the walk of every console command, in order.

A newcomer on a fresh machine needs two commands: one installs and runs the
main job on the built-in example, one runs the tests, exactly as ``.ci/run``
does (checked here without running them).

A new user copies the ``$ multihop ...`` lines of the README's ``console``
blocks one after the other; each must exit with status 0 (later commands use
the files earlier ones wrote, starting with ``multihop example paper >
paper.toml``). ``multihop`` runs as the console script's entry point
(``multihop.cli:main``) with this checkout's ``src`` first on the path,
through a shell (redirections work).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"

#: commands left out of the walk for now, each with the reason; a substring of the command
#: selects it. Empty: every console command of the README runs.
NOT_WALKED_YET: dict[str, str] = {}

CI = ROOT / ".ci" / "run"


def console_commands(text: str) -> list[str]:
    """The ``$ `` lines of the ``console`` code blocks of a Markdown text, in order.

    Examples
    --------
    >>> console_commands("```console\\n$ multihop a\\nout\\n```\\n```bash\\n$ no\\n```")
    ['multihop a']
    """
    out = []
    for block in re.findall(r"^```console\n(.*?)^```", text, flags=re.MULTILINE | re.DOTALL):
        out += [line[2:].strip() for line in block.splitlines() if line.startswith("$ ")]
    return out


def _bash_lines(text: str) -> list[str]:
    """The first line of each ``bash`` block of a Markdown text."""
    return [block.splitlines()[0] for block in
            re.findall(r"^```bash\n(.*?)^```", text, flags=re.MULTILINE | re.DOTALL)]


def test_readme_opens_with_install_and_run_then_the_tests() -> None:
    first, second = _bash_lines(README.read_text(encoding="utf-8"))[:2]
    assert first.startswith("pip install -e . && multihop example paper > paper.toml && ")
    assert "multihop certify paper.toml" in first
    ci = [line.strip() for line in CI.read_text(encoding="utf-8").splitlines()]
    assert second in ci, f"README's test command {second!r} is not what .ci/run runs"
    assert second.endswith("python -m pytest -q -n 2")


def test_readme_lists_commands_that_create_their_inputs() -> None:
    commands = console_commands(README.read_text(encoding="utf-8"))
    assert commands[0] == "multihop example paper > paper.toml"
    assert all(c.startswith("multihop ") for c in commands), commands


@pytest.mark.integration
@pytest.mark.slow
def test_readme_walk(tmp_path: Path) -> None:
    commands = [c for c in console_commands(README.read_text(encoding="utf-8"))
                if not any(key in c for key in NOT_WALKED_YET)]
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", MPLBACKEND="Agg", COLUMNS="100",
               PYTHONPATH=os.pathsep.join([str(ROOT / "src"),
                                           *filter(None, [os.environ.get("PYTHONPATH")])]))
    # the console script's own entry point, with this checkout's src first on the path
    python = f"'{sys.executable}' -c 'import sys; from multihop.cli import main; sys.exit(main())'"
    for command in commands:
        shell = re.sub(r"^multihop\b", python, command)
        proc = subprocess.run(shell, shell=True, cwd=tmp_path, env=env, capture_output=True,
                              text=True, timeout=600, check=False)
        assert proc.returncode == 0, f"$ {command}\n{proc.stdout}\n{proc.stderr}"
        assert "Traceback" not in proc.stderr, f"$ {command}\n{proc.stderr}"
    assert (tmp_path / "paper.toml").is_file()
