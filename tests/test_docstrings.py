"""Every public function and class documents its parameters (numpydoc PR01, PR02, PR03, PR07).

As python-control's ``control/tests/docstrings_test.py``: the flat API
(``multihop.__all__``) and the public names of the submodules below, checked
with :func:`numpydoc.validate.validate` restricted to the parameter checks:
PR01 (a parameter is not documented), PR02 (an unknown parameter is
documented), PR03 (the documented order differs from the signature), PR07 (a
parameter has a type but no description). A frozen
result dataclass documents its fields under "Attributes" (its constructor's
parameters are its fields), which counts as documenting them.
"""

from __future__ import annotations

import importlib
import inspect
import re
import warnings

import numpydoc.validate as numpydoc_validate
import pytest
from numpydoc.docscrape import ClassDoc

CHECKS = ("PR01", "PR02", "PR03", "PR07")
MODULES = ("multihop", "multihop.baselines", "multihop.certificate",
           "multihop.baselines.comparison", "multihop.decomposition", "multihop.examples",
           "multihop.experiments", "multihop.io",
           "multihop.plotting", "multihop.robust", "multihop.simulation",
           "multihop.sweeps")


def _public(modules: tuple[str, ...]) -> dict[str, object]:
    """Public functions and classes by their first name in ``modules`` (each object once)."""
    out: dict[str, object] = {}
    seen: set[int] = set()
    for modname in modules:
        mod = importlib.import_module(modname)
        for name in mod.__all__:
            obj = getattr(mod, name)
            if (inspect.isfunction(obj) or inspect.isclass(obj)) and id(obj) not in seen:
                seen.add(id(obj))
                out[f"{modname}.{name}"] = obj
    return out


def _attributes(obj: object) -> set[str]:
    if not inspect.isclass(obj):
        return set()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # numpydoc warns about sections it does not know
        doc = ClassDoc(obj, config={"show_class_members": False})
    return {n.strip() for p in doc["Attributes"] for n in p.name.split(",")}


def problems(obj: object) -> list[str]:
    """The parameter problems numpydoc finds in ``obj``'s docstring."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = numpydoc_validate.validate(f"{obj.__module__}.{obj.__qualname__}")
    documented = _attributes(obj)
    out = []
    for code, msg in res["errors"]:
        if code not in CHECKS:
            continue
        if code == "PR01":
            missing = {n for n in re.findall(r"'([^']+)'", msg)
                       if n not in documented and not n.startswith("_")}
            if not missing:
                continue
            msg = f"parameters {sorted(missing)} not documented"
        out.append(f"{code} {msg}")
    return out


CASES = _public(MODULES)


@pytest.mark.parametrize("name", sorted(CASES))
def test_public_callables_document_their_parameters(name):
    assert problems(CASES[name]) == []

