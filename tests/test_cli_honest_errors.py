"""Issue 25: exit statuses of ``multihop`` (2 bad input, 1 internal error, 130 Ctrl-C)."""

from __future__ import annotations

from pathlib import Path

import pytest

from multihop.cli.entry import crash_folder, main
from multihop.exceptions import Interrupted, InvalidInputError
from multihop.io.scenario import example_text

PAPER = example_text("paper")


@pytest.fixture
def paper_file(tmp_path: Path) -> Path:
    f = tmp_path / "s.toml"
    f.write_text(PAPER)
    return f


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """``XDG_CACHE_HOME`` in the test's folder; the working folder is another one."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    return tmp_path / "cache"


def _boom(*args: object, **kwargs: object) -> None:
    raise RuntimeError("simulated bug\nsecond line")


def test_internal_error_exit_1_one_line_and_a_saved_traceback(paper_file, cache, capsys,
                                                               monkeypatch):
    monkeypatch.setattr("multihop.decomposition.decompose", _boom)  # imported lazily
    assert main(["analyze", str(paper_file)]) == 1
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("internal error: RuntimeError: simulated bug; the traceback is"
                               " saved in ")
    assert lines[0].endswith("; please report it")
    saved = Path(lines[0].split(" saved in ")[1].split("; please")[0])
    assert saved.parent == crash_folder() == cache / "multihop" / "crashes"
    text = saved.read_text()
    assert "Traceback (most recent call last)" in text
    assert "RuntimeError: simulated bug" in text
    assert "in _boom" in text
    assert f"command: multihop analyze {paper_file}" in text
    assert list(Path.cwd().iterdir()) == []          # nothing in the user's folder


def test_internal_error_with_debug_also_prints_the_traceback(paper_file, cache, capsys,
                                                             monkeypatch):
    monkeypatch.setattr("multihop.decomposition.decompose", _boom)
    assert main(["--debug", "analyze", str(paper_file)]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err
    assert "the traceback is saved in" in err


def test_unwritable_cache_falls_back_to_the_temporary_folder(paper_file, tmp_path, capsys,
                                                             monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocker))
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", None)  # re-read TMPDIR
    monkeypatch.setattr("multihop.decomposition.decompose", _boom)
    assert main(["analyze", str(paper_file)]) == 1
    err = capsys.readouterr().err
    saved = Path(err.split(" saved in ")[1].split("; please")[0])
    assert saved.parent == tmp_path
    assert "simulated bug" in saved.read_text()


@pytest.mark.parametrize("exc", [ValueError("bare"), KeyError("k"), ZeroDivisionError("z")],
                         ids=["ValueError", "KeyError", "ZeroDivisionError"])
def test_builtin_errors_are_internal(paper_file, cache, capsys, monkeypatch, exc):
    def raiser(*args: object, **kwargs: object) -> None:
        raise exc

    monkeypatch.setattr("multihop.decomposition.decompose", raiser)
    assert main(["analyze", str(paper_file)]) == 1
    assert capsys.readouterr().err.startswith(f"internal error: {type(exc).__name__}")


def test_multihop_error_exit_2_one_line(paper_file, capsys, monkeypatch):
    def bad(*args: object, **kwargs: object) -> None:
        raise InvalidInputError("`design.rate` is wrong; use 1", "design.rate")

    monkeypatch.setattr("multihop.decomposition.decompose", bad)
    assert main(["analyze", str(paper_file)]) == 2
    assert capsys.readouterr().err == "error: `design.rate` is wrong; use 1\n"


def test_error_line_comes_without_numpy_runtime_warnings(paper_file, capsys, monkeypatch):
    """Floating-point warnings on the way to an error are dropped; other warnings stay."""
    import warnings

    from multihop.exceptions import NumericalWarning

    def noisy(*args: object, **kwargs: object) -> None:
        warnings.warn("overflow encountered in multiply", RuntimeWarning, stacklevel=1)
        warnings.warn("rank decision close to ambiguous", NumericalWarning, stacklevel=1)
        raise InvalidInputError("`plant.A` is too large; rescale it", "plant.A")

    monkeypatch.setattr("multihop.decomposition.decompose", noisy)
    assert main(["analyze", str(paper_file)]) == 2
    assert capsys.readouterr().err.splitlines() == [
        "error: `plant.A` is too large; rescale it",
        "warning: rank decision close to ambiguous"]


def test_existing_output_names_the_flag(paper_file, tmp_path, capsys, monkeypatch):
    """The library says ``force=True``; the command line says ``--force``."""
    from multihop.exceptions import OutputExistsError

    out = tmp_path / "d.json"

    def exists(*args: object, **kwargs: object) -> None:
        raise OutputExistsError(out)

    assert "pass force=True" in str(OutputExistsError(out))
    monkeypatch.setattr("multihop.decomposition.decompose", exists)
    assert main(["analyze", str(paper_file)]) == 2
    assert capsys.readouterr().err == (f"error: {str(out)!r} exists; pass --force to overwrite"
                                       " it, or choose another path\n")


# -- Ctrl-C: one line, exit 130 ----------------------------------------------------------
def _interrupt(*args: object, **kwargs: object) -> None:
    raise KeyboardInterrupt


def test_ctrl_c_in_a_command_one_line(paper_file, capsys, monkeypatch):
    monkeypatch.setattr("multihop.decomposition.decompose", _interrupt)
    assert main(["analyze", str(paper_file)]) == 130
    assert capsys.readouterr().err == "interrupted\n"


def test_ctrl_c_during_compare_says_it_once(paper_file, capsys, monkeypatch):
    monkeypatch.setattr("multihop.baselines.comparison.compare", _interrupt)
    assert main(["compare", str(paper_file), "--runs", "1"]) == 130
    assert capsys.readouterr().err == "interrupted\n"


def test_ctrl_c_during_run_says_it_once(paper_file, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("multihop.runtime.run_live", _interrupt)
    out = tmp_path / "live.npz"
    assert main(["run", str(paper_file), "--duration", "1", "-o", str(out), "--insecure"]) == 130
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if not ln.startswith("warning: --insecure")]
    assert lines == [f"interrupted: the agents' processes were stopped; nothing was written"
                     f" to {out}"]
    assert not out.exists()


def test_ctrl_c_during_sweep_one_line_how_to_resume(paper_file, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("multihop.sweeps.sweep", _interrupt)
    out = tmp_path / "s.nc"
    assert main(["sweep", str(paper_file), "--vary", "network.period=0.1,0.2", "-o",
                 str(out)]) == 130
    assert capsys.readouterr().err == (f"interrupted: the finished tasks are kept in"
                                       f" {out}.parts; run the same command with --resume to"
                                       " finish the sweep\n")


def test_interrupted_error_is_printed_as_is(capsys, monkeypatch, paper_file):
    def stop(*args: object, **kwargs: object) -> None:
        raise Interrupted("interrupted: kept 3 of 5 parts")

    monkeypatch.setattr("multihop.decomposition.decompose", stop)
    assert main(["analyze", str(paper_file)]) == 130
    assert capsys.readouterr().err == "interrupted: kept 3 of 5 parts\n"


@pytest.mark.slow
@pytest.mark.integration
def test_local_dask_workers_do_not_get_ctrl_c():
    """The terminal's SIGINT reaches the workers too: they keep it blocked (no tracebacks);
    this process gets it back once the cluster is up."""
    import os
    import signal
    import time

    from multihop.sweeps.engine import open_client

    with open_client(None, 1) as client:
        assert signal.SIGINT not in signal.pthread_sigmask(signal.SIG_BLOCK, [])
        pids = set(client.run(os.getpid).values())
        (pid,) = pids
        blocked = client.run(lambda: signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK,
                                                                             []))
        assert list(blocked.values()) == [True]
        os.kill(pid, signal.SIGINT)
        time.sleep(0.5)
        assert set(client.run(os.getpid).values()) == pids   # the same worker, alive


def test_ctrl_c_while_the_workers_start_arrives_after():
    """A Ctrl-C held back during the start is raised at the release, not lost."""
    import signal
    import threading

    from multihop.sweeps.engine import _ctrl_c_held

    # a job started in the background of a non-interactive shell inherits SIGINT ignored
    # (POSIX): Python then installs no handler; this test is about the release, so it
    # puts Python's own handler in place for its duration
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with _ctrl_c_held() as release:
            # to this thread (a test runner may have other threads that do not block it)
            signal.pthread_kill(threading.get_ident(), signal.SIGINT)   # pending: blocked
            with pytest.raises(KeyboardInterrupt):
                release()
    finally:
        signal.signal(signal.SIGINT, previous)
    assert signal.SIGINT not in signal.pthread_sigmask(signal.SIG_BLOCK, [])
