"""Issue 25: ``--help`` of every command shows its text as written (no ``[word]`` lost)."""

from __future__ import annotations

import re
from collections.abc import Iterator

import pytest
import typer.main

from multihop.cli.entry import app, main


def _commands() -> Iterator[tuple[tuple[str, ...], object]]:
    """Every command and subcommand of the app, as (path of names, click command)."""
    def walk(cmd: object, path: tuple[str, ...]) -> Iterator[tuple[tuple[str, ...], object]]:
        yield path, cmd
        for name, sub in sorted(getattr(cmd, "commands", {}).items()):
            yield from walk(sub, (*path, name))

    yield from walk(typer.main.get_command(app), ())


COMMANDS = list(_commands())


def _squash(text: str) -> str:
    """The text without whitespace: the help wraps lines, at spaces and at hyphens."""
    return re.sub(r"\s+", "", text)


def _bracketed(text: str | None) -> list[str]:
    return re.findall(r"\[[^\[\]]*\]", text or "")


def test_the_walk_finds_every_command():
    names = {" ".join(path) for path, _ in COMMANDS}
    assert {"", "run", "agent", "certify", "sweep", "reproduce", "reproduce paper"} <= names
    assert len(names) >= 18


@pytest.mark.parametrize(("path", "cmd"), COMMANDS, ids=[" ".join(p) or "multihop"
                                                         for p, _ in COMMANDS])
def test_help_keeps_every_bracketed_word(capsys, path, cmd):
    assert main([*path, "--help"]) == 0
    shown = _squash(capsys.readouterr().out)
    texts = [getattr(cmd, "help", None)] + [getattr(p, "help", None)
                                             for p in getattr(cmd, "params", [])]
    for text in texts:
        if text:
            first = text.split("\f")[0]
            for word in _bracketed(first):
                assert _squash(word) in shown, (path, word)
            # the first sentence survives whole (nothing eaten between its words)
            assert _squash(first.split(". ")[0])[:60] in shown, (path, first)


def test_run_and_agent_help_give_the_default_port_of_the_code(capsys):
    from multihop.runtime.config import DEFAULT_BASE_PORT

    for cmd in ("run", "agent"):
        assert main([cmd, "--help"]) == 0
        out = _squash(capsys.readouterr().out)
        assert f"[default:{DEFAULT_BASE_PORT}]" in out, cmd
    from pathlib import Path

    doc = Path(__file__).resolve().parents[1] / "docs" / "running.md"
    if doc.exists():
        assert f"(default {DEFAULT_BASE_PORT}," in doc.read_text(encoding="utf-8")


def test_agent_and_certify_help_read_as_written(capsys):
    assert main(["agent", "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "the addresses come from --hosts or [runtime]" in out
    assert main(["certify", "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "  (jitter" not in out
