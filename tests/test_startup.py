"""Start-up: ``import multihop`` and ``multihop --help`` load no heavy optional stack."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

import multihop

HEAVY = ("matplotlib", "xarray", "dask", "pydantic")


def _loaded(code: str) -> dict[str, bool]:
    probe = (f"{code}\nimport json, sys\n"
             f"print(json.dumps({{m: m in sys.modules for m in {list(HEAVY)!r}}}))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True, timeout=120)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_import_multihop_loads_no_plotting_dask_xarray_or_pydantic():
    assert _loaded("import multihop") == dict.fromkeys(HEAVY, False)


@pytest.mark.slow
def test_cli_help_loads_no_plotting_dask_xarray_or_pydantic():
    code = ("import contextlib, io\nfrom multihop.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    try:\n        main(['--help'])\n    except SystemExit:\n        pass")
    assert _loaded(code) == dict.fromkeys(HEAVY, False)


def test_every_public_name_resolves_lazily():
    for name in multihop.__all__:
        assert getattr(multihop, name) is not None
    assert set(multihop.__all__) <= set(dir(multihop))
    assert isinstance(multihop.__version__, str)
    with pytest.raises(AttributeError, match="no attribute 'nonsense'"):
        multihop.nonsense  # noqa: B018


def test_submodules_are_reachable_as_attributes():
    """``multihop.io.scenario.dumps_scenario`` (the tutorial's spelling) still works lazily."""
    import multihop

    assert multihop.io.scenario.dumps_scenario is not None
    assert multihop.robust.certify_robust is not None
