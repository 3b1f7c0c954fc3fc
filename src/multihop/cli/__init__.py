"""The command line: ``multihop`` (typer app in :mod:`multihop.cli.entry`, one module per job)."""

from .entry import app, main

__all__ = ["app", "main"]
