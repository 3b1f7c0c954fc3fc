"""Error hierarchy of multihop.

Every error raised on purpose by the library derives from :class:`MultihopError`
and from the builtin that describes it best, so that callers may catch either
``multihop.MultihopError`` or the builtin (``ValueError``, ``KeyError`` ...).
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "CertificateError",
    "DesignError",
    "Interrupted",
    "InvalidInputError",
    "MultihopError",
    "NotDetectableError",
    "NumericalWarning",
    "OutputExistsError",
]


class MultihopError(Exception):
    """Base class of all errors raised deliberately by multihop.

    The message is a plain string built where the error is raised: what is
    wrong (expected against actual) and the fix. A message that tells the
    caller to pass an argument names it as the library spells it
    (``force=True``); the command line has its own line for the errors whose
    fix is one of its flags (:class:`OutputExistsError` says ``--force``).

    Parameters
    ----------
    message : str
        What is wrong and the fix.

    Examples
    --------
    >>> str(InvalidInputError("`network.period` must be > 0; got -1.0", "network.period"))
    '`network.period` must be > 0; got -1.0'
    """

    def __init__(self, message: str = "") -> None:
        super().__init__(message)


class InvalidInputError(MultihopError, ValueError):
    """Input with the wrong shape, type or value.

    Parameters
    ----------
    message : str
        What is wrong, with expected against actual and the fix.
    field : str, optional
        The dotted path of the offending input (e.g. ``agents[2].C``) when it
        is known, else ``None``; kept as the attribute ``field``.
    detail : str, optional
        What the message says about that field, without its name, when the
        message is ```field` detail`` (build both with :meth:`at_field`), so
        that a file reader can name the field by its own path
        (:mod:`multihop.io.scenario_errors`); ``None`` otherwise.

    Examples
    --------
    >>> e = InvalidInputError.at_field("must be > 0; got -1.0", "network.period")
    >>> e.field, e.detail
    ('network.period', 'must be > 0; got -1.0')
    >>> InvalidInputError("the plant has no states", "plant.A").detail is None
    True
    """

    def __init__(self, message: str, field: str | None = None, *,
                 detail: str | None = None) -> None:
        super().__init__(message)
        self.field = field
        self.detail = detail

    @classmethod
    def at_field(cls, detail: str, field: str) -> InvalidInputError:
        """The error about one named field: the message is ```field` detail``.

        Parameters
        ----------
        detail : str
            What is wrong with the field and the fix, without the field's name.
        field : str
            The dotted path of the field.

        Returns
        -------
        InvalidInputError
            With ``field`` and ``detail`` kept, so that a file reader can put its
            own path for the field in front of ``detail``.

        Examples
        --------
        >>> e = InvalidInputError.at_field("must be > 0; got -1.0", "network.period")
        >>> str(e), e.detail
        ('`network.period` must be > 0; got -1.0', 'must be > 0; got -1.0')
        """
        return cls(f"`{field}` {detail}", field, detail=detail)


class OutputExistsError(InvalidInputError):
    """An output exists and replacing it was not asked for (``force=False``).

    Parameters
    ----------
    path : path-like
        The existing output; kept as the attribute ``path``.
    field : str, optional
        The dotted path of the argument that named it (default ``"output"``).

    Examples
    --------
    >>> str(OutputExistsError("a{1}.nc"))
    "'a{1}.nc' exists; pass force=True to overwrite it, or choose another path"
    """

    def __init__(self, path: Any, field: str | None = "output") -> None:
        super().__init__(f"{str(path)!r} exists; pass force=True to overwrite it, or choose"
                         " another path", field)
        self.path = path

    def __reduce__(self) -> tuple[Any, ...]:  # pickled by its path, not by its message
        return type(self), (self.path, self.field)


class NotDetectableError(MultihopError, ValueError):
    """The plant is not collectively alpha-detectable over the network.

    Parameters
    ----------
    message : str
        The diagnosis: failing agents, their slow modes and the fix.

    Attributes
    ----------
    failing : dict
        Agent name -> tuple of the unobservable eigenvalues (at the final hop)
        whose real part is not below ``-rate``.
    rate : float
        The requested rate alpha.
    best_rate : float
        Supremum of the rates this network can certify (``multihop.best_rate``).
    modes : tuple of multihop.diagnosis.SlowModes
        Each group of slow modes once, with the agents that miss it and whether
        a sensor or an edge would help.
    agents : tuple of multihop.diagnosis.AgentStatus
        Every agent, the failing ones with ``detectable`` False.
    """

    def __init__(
        self, message: str, failing: dict[str, tuple[complex, ...]], rate: float,
        best_rate: float, *, modes: tuple[Any, ...] = (), agents: tuple[Any, ...] = ()
    ) -> None:
        super().__init__(message)
        self.failing = failing
        self.rate = rate
        self.best_rate = best_rate
        self.modes = modes
        self.agents = agents


class DesignError(MultihopError, ValueError):
    """Observer gains meeting Property 1 could not be computed as requested.

    Parameters
    ----------
    message : str
        What failed and what to do.
    """


class Interrupted(MultihopError):
    """Work stopped by the user (Ctrl-C); the message says what was kept and how to go on.

    The command line prints the message as one line and exits with status 130.
    """


class NumericalWarning(UserWarning):
    """A numerical decision (rank, defective eigenvalue ...) is close to ambiguous."""


class CertificateError(MultihopError, ValueError):
    """A certificate could not be computed as requested (unstable design, a method that
    breaks down numerically, a budget that is too small); the message says what to do.

    Parameters
    ----------
    message : str
        What failed and what to do.
    """
