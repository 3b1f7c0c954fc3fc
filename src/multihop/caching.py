"""The one caching policy: a value derived from a frozen object is kept on that object.

A design's error dynamics (:func:`multihop.errordyn.error_dynamics`), its
simulation matrices (:meth:`multihop.simulation.engine.ObserverMatrices.cached`),
their step maps and kernels, the resolved settings of a scenario: each is a
pure function of one frozen object (and a few hashable arguments), built on
first use and kept in that object's own instance dictionary, as
:class:`functools.cached_property` does. So

* the value lives exactly as long as its owner, with no global table, no
  ``id()`` keys and no weak references;
* a changed object (``dataclasses.replace``, a new file) is a new owner with
  nothing kept: a kept value can never be stale;
* nothing is threaded through signatures: asking again is free;
* the kept values are not fields: they do not take part in ``==``, ``repr``
  or ``dataclasses.asdict``, and they are not pickled (a Dask worker rebuilds
  what it needs).

Use :func:`functools.cached_property` where the owner's class can build the
value itself; use :func:`kept` where a module above the owner builds it (the
design must not import its error dynamics or the simulator). A table that
grows with an argument (step lengths, overrides) is itself such a value
(:func:`table`), bounded by the code that fills it.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from typing import Any, TypeVar

__all__ = ["kept", "table"]

T = TypeVar("T")

#: the name of the kept values in the owner's ``__dict__``
SLOT = "_multihop_kept"


class _Kept(dict[Any, Any]):
    """The kept values of one owner: a dict that pickles (and copies) empty."""

    def __reduce__(self) -> tuple[type[_Kept], tuple[()]]:
        return (_Kept, ())


def kept(owner: Any, build: Callable[..., T], *key: Hashable) -> T:
    """``build(owner, *key)``, computed once per owner object and key and kept on it.

    Parameters
    ----------
    owner : object
        A frozen object with an instance ``__dict__`` (a frozen dataclass).
    build : callable
        A pure function of ``owner`` and ``key``; it identifies the value
        together with ``key``.
    *key : hashable
        Further arguments of ``build``.

    Returns
    -------
    object
        The kept value (the same object on every call).

    Examples
    --------
    >>> from multihop import example_scenario
    >>> sc = example_scenario("paper")
    >>> def agents(scenario):
    ...     return len(scenario.agents)
    >>> kept(sc, agents), kept(sc, agents) is kept(sc, agents)
    (4, True)
    >>> sc.replace(name="other").__dict__.get(SLOT) is None    # a new owner keeps nothing
    True
    """
    store = owner.__dict__.get(SLOT)
    if store is None:
        store = owner.__dict__.setdefault(SLOT, _Kept())
    k = (build, *key)
    try:
        return store[k]  # type: ignore[no-any-return]
    except KeyError:
        pass
    value = build(owner, *key)
    return store.setdefault(k, value)  # type: ignore[no-any-return]  # one winner if racing


def _new_table(owner: Any, *key: Hashable) -> dict[Any, Any]:
    return {}


def table(owner: Any, *key: Hashable) -> dict[Any, Any]:
    """The kept table ``key`` of ``owner``: an empty dict on first use, filled by the caller.

    Examples
    --------
    >>> from multihop import example_scenario
    >>> sc = example_scenario("paper")
    >>> table(sc, "demo") is table(sc, "demo") is not table(sc, "other")
    True
    """
    return kept(owner, _new_table, *key)
