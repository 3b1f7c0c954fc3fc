"""Disturbances of Section II: process ``d_0``, measurement ``d_i``, communication ``w_ij``.

Signals
-------
* ``d_0(t)`` (n) enters ``dx/dt = A x + d_0`` and ``d_i(t)`` (m_i) enters
  ``y_i = C_i x + d_i``; both are held constant on each hold step
  ``[g h, (g + 1) h)`` (zero-order hold, ``g = 0, 1, ...``, ``T / h`` integer).
* ``w_ij(k)`` (n) is added to the estimate agent ``j`` sends to agent ``i`` at
  its ``k``-th exchange (``k = 0, 1, ...``; with jitter, the ``k``-th firing of
  the receiver's timer): one value per message.

Bound convention
----------------
The paper's ``|d|`` is the Euclidean norm of the stacked
``d = (d_0, d_1, ..., d_p)`` and ``|w|`` that of the stacked
``w = col_i col_{j in N_i} w_ij`` (the orders of :mod:`multihop.errordyn`).
The scenario gives one bound per *block*: ``process`` bounds ``|d_0|``,
``measurement`` bounds every ``|d_i|`` and ``communication`` every
``|w_ij|`` (Euclidean norms), and each block is drawn within its own bound.
Hence ``|d|∞ <= sqrt(process² + p_s measurement²)`` (``p_s`` agents with a
sensor) and ``|w|∞ <= sqrt(E) communication`` (``E`` edges), see
:func:`stacked_bounds`. The simulation reports the *realised* sup-norms
(``Trajectory.d_sup``, ``w_sup``): the largest stacked norm over the hold
steps used, and over the exchange rounds (messages actually delivered).

Distributions (each honours its bound exactly)
----------------------------------------------
``"ball"``: uniform in the Euclidean ball of radius ``bound``.
``"box"``: uniform in the cube ``[-b, b]^dim`` with ``b = bound / sqrt(dim)``
(the largest cube inside the ball). ``"gaussian"``: every entry
``N(0, (bound / 2)²)``, and a sample whose norm exceeds ``bound`` is scaled
down onto the sphere of radius ``bound``.

Seeding
-------
Run ``r`` of a batch uses the seed ``seed + r`` (so run 0 is the single run
with ``seed``). Each run's :class:`numpy.random.SeedSequence` is split with
``spawn`` into independent streams, in the order of :data:`STREAMS`:
process, measurement, communication, jitter, loss. Values are drawn in
chunks of :data:`CHUNK` indices (hold steps or exchange rounds), so a value
depends only on the seed and its index: not on the duration, on the event
schedule, nor on which other disturbances are switched on.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from ..exceptions import InvalidInputError

__all__ = [
    "CHUNK",
    "NOISE_KINDS",
    "STREAMS",
    "BallNoise",
    "BlockStream",
    "BoxNoise",
    "GaussianNoise",
    "NoiseModel",
    "noise",
    "run_streams",
    "stacked_bounds",
]

Array = NDArray[np.float64]

#: number of indices drawn at once by every random stream (fixed: changing it changes the values)
CHUNK = 256

#: bytes of one block of runs drawn (and reduced) together: about the size of a core's L2 cache
RUN_BLOCK = 256 * 1024

#: the independent random streams of one run, in ``SeedSequence.spawn`` order
STREAMS = ("process", "measurement", "communication", "jitter", "loss")


def run_streams(seed: int) -> dict[str, np.random.Generator]:
    """The independent generators of one run.

    Parameters
    ----------
    seed : int
        Seed of the run; every stream is derived from it.

    Returns
    -------
    dict of str to numpy.random.Generator
        One generator per name of :data:`STREAMS`.

    Examples
    --------
    >>> g = run_streams(0)
    >>> sorted(g) == sorted(STREAMS)
    True
    >>> float(run_streams(0)["loss"].random()) == float(g["loss"].random())
    True
    """
    children = np.random.SeedSequence(int(seed)).spawn(len(STREAMS))
    return {name: np.random.default_rng(s) for name, s in zip(STREAMS, children, strict=True)}


#: relative shrink applied to samples scaled onto the bound, so that rounding never exceeds it
_SHRINK = 1.0 - 8 * np.finfo(float).eps


def _mask(dims: NDArray[np.int64], width: int) -> Array:
    return (np.arange(width)[None, :] < dims[:, None]).astype(float)


def sum_squares(a: Array) -> Array:
    """``np.sum(a * a, axis=(2, 3))`` of ``a`` (k, C, B, W), bitwise, in fewer passes.

    numpy reduces a contiguous run of fewer than 8 elements in order,
    ``((a_0^2 + a_1^2) + a_2^2) + ...``; over such short trailing axes its
    reduction loop costs several nanoseconds per element. For ``B W < 8`` the
    same sums are taken here in the same order, one vectorised pass per term
    (about five times faster); otherwise ``np.sum`` itself.

    Examples
    --------
    >>> a = np.random.default_rng(0).standard_normal((3, 5, 2, 3))
    >>> bool(np.array_equal(sum_squares(a), np.sum(a * a, axis=(2, 3))))
    True
    """
    k, C, B, W = a.shape
    if B * W >= 8 or B * W == 0 or not a.flags.c_contiguous:
        return np.sum(a * a, axis=(2, 3))
    v = a.reshape(k, C, B * W)
    out = np.multiply(v[..., 0], v[..., 0])
    term = np.empty_like(out)
    for i in range(1, B * W):
        np.multiply(v[..., i], v[..., i], out=term)
        out += term
    return out


@dataclass(frozen=True)
class _Noise:
    """Random vectors whose Euclidean norm never exceeds ``bound``."""

    bound: float
    kind: ClassVar[str] = ""

    def __post_init__(self) -> None:
        try:
            b = float(self.bound)
        except (TypeError, ValueError) as err:
            raise InvalidInputError(f"noise `bound` must be a number; got {self.bound!r}",
                                    "bound") from err
        if not math.isfinite(b) or b < 0:
            raise InvalidInputError(f"noise `bound` must be finite and >= 0; got {b}", "bound")
        object.__setattr__(self, "bound", b)

    def draw(self, rng: np.random.Generator, count: int, dims: Sequence[int],
             width: int) -> Array:
        """``count`` samples of ``len(dims)`` blocks, block ``b`` of size ``dims[b]``.

        Returns
        -------
        ndarray, shape (count, len(dims), width)
            Zero-padded beyond each block's size; every block has norm <= bound.
        """
        dims_a = np.asarray(dims, dtype=np.int64)
        return self._draw(rng, count, dims_a, width) * _mask(dims_a, width)

    def _draw(self, rng: np.random.Generator, count: int, dims: NDArray[np.int64],
              width: int) -> Array:  # pragma: no cover - abstract
        raise NotImplementedError

    def draw_runs(self, rngs: Sequence[np.random.Generator], count: int, dims: Sequence[int],
                  width: int, out: Array | None = None) -> Array:
        """:meth:`draw` for every run's generator: ``(runs, count, len(dims), width)``.

        Bitwise ``np.stack([draw(rng, ...) for rng in rngs])`` (written into ``out``
        when given); models whose samples are an affine map of uniform numbers
        fill the array in place instead.
        """
        if out is None:
            return np.stack([self.draw(rng, count, dims, width) for rng in rngs])
        for r, rng in enumerate(rngs):
            out[r] = self.draw(rng, count, dims, width)
        return out


@dataclass(frozen=True)
class BallNoise(_Noise):
    """Uniform in the Euclidean ball of radius ``bound``.

    Parameters
    ----------
    bound : float
        Bound (>= 0) on the Euclidean norm of every sample.

    Examples
    --------
    >>> v = BallNoise(0.5).draw(np.random.default_rng(1), 1000, [3], 3)
    >>> bool(np.linalg.norm(v, axis=-1).max() <= 0.5)
    True
    """

    kind: ClassVar[str] = "ball"

    def _draw(self, rng: np.random.Generator, count: int, dims: NDArray[np.int64],
              width: int) -> Array:
        g = rng.standard_normal((count, dims.size, width)) * _mask(dims, width)
        u = rng.random((count, dims.size))
        nrm = np.linalg.norm(g, axis=-1)
        safe = np.where(dims > 0, dims, 1)
        radius = self.bound * _SHRINK * u ** (1.0 / safe)
        scale = np.divide(radius, nrm, out=np.zeros_like(nrm), where=nrm > 0)
        return g * scale[..., None]


@dataclass(frozen=True)
class BoxNoise(_Noise):
    """Uniform in the cube ``[-b, b]^dim``, ``b = bound / sqrt(dim)`` (inside the ball).

    Parameters
    ----------
    bound : float
        Bound (>= 0) on the Euclidean norm of every sample.

    Examples
    --------
    >>> v = BoxNoise(1.0).draw(np.random.default_rng(1), 1000, [4], 4)
    >>> bool(np.abs(v).max() <= 0.5)
    True
    """

    kind: ClassVar[str] = "box"

    def _draw(self, rng: np.random.Generator, count: int, dims: NDArray[np.int64],
              width: int) -> Array:
        half = self.bound * _SHRINK / np.sqrt(np.where(dims > 0, dims, 1))
        return rng.uniform(-1.0, 1.0, (count, dims.size, width)) * half[None, :, None]

    def draw_runs(self, rngs: Sequence[np.random.Generator], count: int, dims: Sequence[int],
                  width: int, out: Array | None = None) -> Array:
        """Every run's :meth:`draw` into one array, scaled in place (bitwise the same).

        ``uniform(-1, 1)`` is ``-1 + 2 U`` with ``U = random()``: drawn with
        ``random(out=...)`` per run, then ``2 U - 1``, the scale and the mask
        once over the whole block (the same operations on the same numbers).
        """
        d = np.asarray(dims, dtype=np.int64)
        if out is None:
            out = np.empty((len(rngs), count, d.size, width))
        for r, rng in enumerate(rngs):
            rng.random(out=out[r])
        out *= 2.0
        out -= 1.0
        half = self.bound * _SHRINK / np.sqrt(np.where(d > 0, d, 1))
        # the same products as ``out *= half[:, None]`` and ``out *= mask``, by scalars: a
        # broadcast over the short trailing axes costs ten times more per element
        if d.size and bool(np.all(half == half[0])):
            out *= float(half[0])
        else:
            for b in range(d.size):
                out[:, :, b] *= float(half[b])
        for short in np.flatnonzero(d < width).tolist():
            out[:, :, short, int(d[short]):] *= 0.0
        return out


@dataclass(frozen=True)
class GaussianNoise(_Noise):
    """Entries ``N(0, (bound/2)²)``; samples with norm above ``bound`` are scaled onto it.

    Parameters
    ----------
    bound : float
        Bound (>= 0) on the Euclidean norm of every sample.

    Examples
    --------
    >>> v = GaussianNoise(0.1).draw(np.random.default_rng(1), 1000, [2], 2)
    >>> bool(np.linalg.norm(v, axis=-1).max() <= 0.1)
    True
    """

    kind: ClassVar[str] = "gaussian"

    def _draw(self, rng: np.random.Generator, count: int, dims: NDArray[np.int64],
              width: int) -> Array:
        g = rng.standard_normal((count, dims.size, width)) * _mask(dims, width)
        g *= self.bound / 2
        nrm = np.linalg.norm(g, axis=-1)
        scale = np.minimum(1.0, np.divide(self.bound * _SHRINK, nrm, out=np.ones_like(nrm),
                                          where=nrm > 0))
        return g * scale[..., None]


NoiseModel = BallNoise | BoxNoise | GaussianNoise

NOISE_KINDS: dict[str, type[_Noise]] = {"ball": BallNoise, "box": BoxNoise,
                                        "gaussian": GaussianNoise}


def noise(kind: str, bound: float) -> NoiseModel:
    """The noise model of a scenario's ``kind`` with the given bound.

    Parameters
    ----------
    kind : str
        ``"ball"``, ``"box"`` or ``"gaussian"``.
    bound : float
        Bound on the Euclidean norm of every sample.

    Returns
    -------
    NoiseModel

    Examples
    --------
    >>> noise("box", 0.1)
    BoxNoise(bound=0.1)
    """
    if kind not in NOISE_KINDS:
        raise InvalidInputError.at_field(
            f"= {kind!r} is unknown; use one of"
            f" {', '.join(repr(k) for k in NOISE_KINDS)}", "simulation.disturbances.kind")
    return NOISE_KINDS[kind](bound)  # type: ignore[return-value]


def stacked_bounds(p_sensing: int, edges: int, process: float, measurement: float,
                   communication: float) -> tuple[float, float]:
    """A priori bounds on ``|d|∞`` and ``|w|∞`` of the stacked vectors.

    Parameters
    ----------
    p_sensing : int
        Number of agents with a sensor (``m_i > 0``).
    edges : int
        Number of edges ``E`` (messages per exchange round).
    process, measurement, communication : float
        The per-block bounds of :class:`~multihop.io.scenario.DisturbanceSpec`.

    Examples
    --------
    >>> [round(b, 12) for b in stacked_bounds(4, 4, 0.03, 0.02, 0.01)]
    [0.05, 0.02]
    """
    return (math.sqrt(process**2 + p_sensing * measurement**2),
            math.sqrt(edges) * communication)


class BlockStream:
    """Values ``v[index]`` of shape ``(runs, B, width)``: random, user arrays or callables.

    ``B`` blocks of sizes ``dims`` (zero padded to ``width``). Random values
    are drawn, run by run from that run's generator, in chunks of
    :data:`CHUNK` consecutive indices, in index order.

    Parameters
    ----------
    name : str
        Field name used in messages (``"process"``, ...).
    runs : int
    dims : sequence of int
        Block sizes.
    width : int
        Padded block width.
    """

    def __init__(self, name: str, runs: int, dims: Sequence[int], width: int) -> None:
        self.name = name
        self.runs = runs
        self.dims = np.asarray(dims, dtype=np.int64)
        self.width = width
        self.active = False
        self._draw: Callable[[np.random.Generator, int], Array] | None = None
        self._rngs: Sequence[np.random.Generator] = ()
        self._array: Array | None = None
        self._func: Callable[[Any], Any] | None = None
        self._arg: Callable[[int], Any] = lambda k: k
        self._chunks: dict[int, Array] = {}
        self._sq: dict[int, Array] = {}
        self._major: set[int] = set()            # chunks stored index-major (CHUNK, runs, ...)
        #: store the chunks drawn by ``draw_runs`` index-major (``get`` is one contiguous
        #: slab: steps one at a time) or run-major, as drawn (a period's values of a run are
        #: then contiguous: composed hold steps, :func:`.kernels.gather`)
        self.index_major = True
        self._draw_runs: Callable[[Sequence[np.random.Generator], int, Array], Array] | None \
            = None
        self._next_chunk = 0
        self._scatter_idx: tuple[NDArray[np.int64], NDArray[np.int64]] | None = None
        self.flat = int(self.dims.sum()) if isinstance(dims, np.ndarray) else int(sum(dims))

    @property
    def _scatter(self) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Block and entry of each flat sample (built on first use: most streams never need it)."""
        if self._scatter_idx is None:
            bidx = np.repeat(np.arange(self.dims.size), self.dims)
            qidx = np.concatenate([np.arange(d) for d in self.dims]) if self.dims.size \
                else np.zeros(0, np.int64)
            self._scatter_idx = (bidx, qidx.astype(np.int64))
        return self._scatter_idx

    # -- constructors -----------------------------------------------------------------
    @classmethod
    def random(cls, name: str, draw: Callable[[np.random.Generator, int], Array],
               rngs: Sequence[np.random.Generator], dims: Sequence[int],
               width: int,
               draw_runs: Callable[[Sequence[np.random.Generator], int, Array], Array]
               | None = None,
               ) -> BlockStream:
        """Drawn by ``draw(rng, count) -> (count, B, width)`` from one generator per run.

        ``draw_runs(rngs, count, out)``, optional, draws every run of ``rngs`` at
        once into ``out`` ``(len(rngs), count, B, width)`` (bitwise the stacked
        ``draw``; :meth:`BoxNoise.draw_runs`). The chunk is then drawn a few runs
        at a time (:data:`RUN_BLOCK`) and its squared norms taken while the
        block is in cache.
        """
        s = cls(name, len(rngs), dims, width)
        s._draw, s._rngs, s.active = draw, rngs, True
        s._draw_runs = draw_runs
        return s

    @property
    def drawn(self) -> bool:
        """True for a random stream (its chunks know their squared norms: :meth:`sq`)."""
        return self._draw is not None

    def sq(self, lo: int, hi: int) -> Array:
        """``|v[g]|^2`` (summed over blocks) for ``lo <= g < hi`` of one chunk, ``(runs, hi - lo)``.

        Random streams only; the chunk must not be released yet. Inactive: zeros.
        """
        if not self.active:
            return np.zeros((self.runs, hi - lo))
        c = lo // CHUNK
        self.get(hi - 1)                         # drawn
        sq = self._sq.get(c)
        if sq is None:
            block = self._chunks[c]
            sq = self._sq[c] = sum_squares(block)         # the sums of the event queue
        return sq[:, lo - c * CHUNK:hi - c * CHUNK]

    @classmethod
    def from_array(cls, name: str, values: Any, runs: int, dims: Sequence[int],
                   width: int, unit: str) -> BlockStream:
        """User samples, shape ``(L, F)`` or ``(runs, L, F)``.

        ``F = sum(dims)``; when every block has size ``width`` the trailing
        axis may also be given as ``(B, width)``.
        """
        s = cls(name, runs, dims, width)
        a = np.asarray(values, dtype=float)
        blocked = (s.dims.size, width)
        if a.ndim >= 2 and a.shape[-2:] == blocked and np.all(s.dims == width) \
                and a.ndim in (3, 4):
            a = a.reshape(*a.shape[:-2], s.flat)
        if a.ndim == 2:
            a = np.broadcast_to(a, (runs, *a.shape))
        if a.ndim != 3 or a.shape[0] != runs or a.shape[2] != s.flat:
            raise InvalidInputError.at_field(
                f"array has shape {np.shape(values)}; expected ({unit}, {s.flat}) or"
                f" (runs={runs}, {unit}, {s.flat})", name)
        if not np.all(np.isfinite(a)):
            raise InvalidInputError.at_field("array contains NaN or inf", name)
        s._array = s._unflatten(a)
        s.active = True
        return s

    @classmethod
    def from_callable(cls, name: str, func: Callable[[Any], Any], runs: int,
                      dims: Sequence[int], width: int,
                      arg: Callable[[int], Any]) -> BlockStream:
        """``func(arg(index))`` returns ``F = sum(dims)`` numbers (or ``(B, width)``)."""
        s = cls(name, runs, dims, width)
        s._func, s._arg, s.active = func, arg, True
        return s

    # -- access -----------------------------------------------------------------------
    def _unflatten(self, flat: Array) -> Array:
        out = np.zeros((*flat.shape[:-1], self.dims.size, self.width))
        out[..., self._scatter[0], self._scatter[1]] = flat
        return out

    def length(self) -> int | None:
        """Number of indices a user array provides (``None`` otherwise)."""
        return None if self._array is None else int(self._array.shape[1])

    def get(self, index: int) -> Array:
        """``v[index]``, shape ``(runs, B, width)``; zeros if the stream is inactive."""
        if not self.active:
            return np.zeros((self.runs, self.dims.size, self.width))
        if self._array is not None:
            if index >= self._array.shape[1]:
                raise InvalidInputError.at_field(
                    f"array has {self._array.shape[1]} rows; the simulation"
                    f" needs row {index} (give at least {index + 1})", self.name)
            return self._array[:, index]
        if self._func is not None:
            return self._call(index)
        c = index // CHUNK
        while self._next_chunk <= c:
            assert self._draw is not None
            if self._draw_runs is None:
                self._chunks[self._next_chunk] = np.stack(
                    [self._draw(rng, CHUNK) for rng in self._rngs])
            else:
                self._fill(self._next_chunk)
            self._next_chunk += 1
        if c in self._major:
            return self._chunks[c][index % CHUNK]
        return self._chunks[c][:, index % CHUNK]

    def span(self, lo: int, hi: int) -> Array:
        """``v[lo], ..., v[hi - 1]`` stacked: shape ``(runs, hi - lo, B, width)`` (a new array).

        The values of :meth:`get` (zeros if the stream is inactive), gathered a
        chunk at a time instead of one index at a time (:mod:`.stacked`).
        """
        shape = (self.runs, hi - lo, self.dims.size, self.width)
        if not self.active or hi <= lo:
            return np.zeros(shape)
        if self._array is not None:
            self.get(hi - 1)                     # the message for a short array
            return np.array(self._array[:, lo:hi])
        if self._func is not None:
            return np.stack([self._call(i) for i in range(lo, hi)], axis=1)
        self.get(hi - 1)                         # drawn
        out = np.empty(shape)
        i = lo
        while i < hi:
            c = i // CHUNK
            j = min(hi, (c + 1) * CHUNK)
            block = self._chunks[c]
            a, b = i - c * CHUNK, j - c * CHUNK
            out[:, i - lo:j - lo] = block[a:b].transpose(1, 0, 2, 3) if c in self._major \
                else block[:, a:b]
            i = j
        return out

    def _fill(self, c: int) -> None:
        """Draw chunk ``c`` a block of runs at a time, with its squared norms (in cache)."""
        assert self._draw_runs is not None
        R, B, W = len(self._rngs), self.dims.size, self.width
        major = self.index_major
        block = np.empty((CHUNK, R, B, W) if major else (R, CHUNK, B, W))
        sq = np.empty((R, CHUNK))
        step = max(1, RUN_BLOCK // max(1, CHUNK * B * W * 8))
        tmp = np.empty((min(step, R), CHUNK, B, W)) if major else block
        for r0 in range(0, R, step):
            k = min(step, R - r0)
            part = self._draw_runs(self._rngs[r0:r0 + k], CHUNK,
                                   tmp[:k] if major else block[r0:r0 + k])
            sq[r0:r0 + k] = sum_squares(part)
            if major:
                block[:, r0:r0 + k] = part.transpose(1, 0, 2, 3)
        self._chunks[c], self._sq[c] = block, sq
        if major:
            self._major.add(c)

    def _call(self, index: int) -> Array:
        assert self._func is not None
        arg = self._arg(index)
        try:
            v = np.asarray(self._func(arg), dtype=float)
        except (TypeError, ValueError) as err:
            raise InvalidInputError.at_field(f"callable failed at {arg!r}: {err}",
                                    self.name) from err
        if v.shape == (self.dims.size, self.width) and np.all(self.dims == self.width):
            v = v.reshape(self.flat)
        if v.shape != (self.flat,) or not np.all(np.isfinite(v)):
            raise InvalidInputError.at_field(
                f"callable returned shape {v.shape} at {arg!r}; expected"
                f" ({self.flat},) finite numbers", self.name)
        return np.broadcast_to(self._unflatten(v), (self.runs, self.dims.size, self.width))

    def release(self, below: int) -> None:
        """Forget random chunks holding only indices ``< below`` (they will not be asked again)."""
        for c in [c for c in self._chunks if (c + 1) * CHUNK <= below]:
            del self._chunks[c]
            self._sq.pop(c, None)
            self._major.discard(c)
