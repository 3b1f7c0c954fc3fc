"""Sizes and repeats of the full benchmark and of ``--quick`` (tiny, for the test suite)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["FULL", "QUICK", "Config"]


@dataclass(frozen=True)
class Config:
    """What one benchmark run measures.

    Attributes
    ----------
    quick : bool
    sim_sizes : tuple of int
        Agents of the ring and random 3-regular cases of the speed/accuracy table.
    sim_n : int
        Plant states of those cases.
    periods : int
        Horizon of the engine runs (exchange periods).
    baseline_periods_large : int
        Shorter horizon of solve_ivp / Euler from ``large_p`` agents on (their
        time is extrapolated per period).
    dense_periods : int
        Horizon of the dense-matrix solve_ivp (extrapolated per period).
    large_p : int
    reference_max_size : int
        Largest stacked state ``n (p + 1)`` for the stacked-expm reference.
    dense_max_size : int
        Largest stacked state for the dense-matrix solve_ivp.
    hold_divisions : int
        Hold steps per period with noise (``h = T / hold_divisions``).
    repeats, baseline_repeats : int
        Timing repeats (medians) of the engine and of the baselines.
    design_p : tuple of int
        Agents of the design-cost sweep over ``p`` (random 3-regular graphs).
    design_ring_p : tuple of int
        Agents of the same sweep on directed rings.
    design_p_n : int
        Plant states of the sweeps over ``p``.
    design_n : tuple of int
        Plant states of the sweep over ``n``.
    design_n_p : int
        Agents of the sweep over ``n``.
    certificate_max_size : int
        Largest ``n p`` for the dense Lemma-1 matrices and the Lyapunov certificate.
    direct_max_size : int
        Largest ``n p`` for the direct certificate (the slowest stage).
    mc_runs : int
        Monte Carlo runs (batched, and as a loop of single runs).
    mc_duration : float
    flop_batches : tuple of (case, runs)
        Shapes of the inner-loop flop-rate measurement.
    memory_case : tuple of (p, n, periods)
        The large stored noisy simulation whose peak memory is a target.
    mc_large_runs, mc_large_duration : int, float
        The large chunked batch of the paper's example (issue 15: 10 000 runs).
    mc_network : tuple of (p, runs)
        The large batch on a random 3-regular graph (issue 15: 100 agents, 100 runs).
    """

    quick: bool
    sim_sizes: tuple[int, ...]
    sim_n: int
    periods: int
    baseline_periods_large: int
    dense_periods: int
    large_p: int
    reference_max_size: int
    dense_max_size: int
    hold_divisions: int
    repeats: int
    baseline_repeats: int
    design_p: tuple[int, ...]
    design_ring_p: tuple[int, ...]
    design_p_n: int
    design_n: tuple[int, ...]
    design_n_p: int
    certificate_max_size: int
    direct_max_size: int
    mc_runs: int
    mc_duration: float
    flop_batches: tuple[tuple[str, int], ...]
    memory_case: tuple[int, int, int]
    mc_large_runs: int = 10_000
    mc_large_duration: float = 10.0
    mc_network: tuple[int, int] = (100, 100)


FULL = Config(
    quick=False, sim_sizes=(10, 100, 1000), sim_n=20, periods=100, baseline_periods_large=5,
    dense_periods=10, large_p=1000, reference_max_size=2500, dense_max_size=2500,
    hold_divisions=10, repeats=5, baseline_repeats=3,
    design_p=(10, 20, 50, 100, 200, 500, 1000), design_ring_p=(10, 20, 50, 100, 200, 500),
    design_p_n=10, design_n=(4, 8, 12, 16, 20, 24, 32, 40), design_n_p=20,
    certificate_max_size=500, direct_max_size=200, mc_runs=1000, mc_duration=10.0,
    flop_batches=(("paper", 1000), ("regular3-100", 100)), memory_case=(1000, 20, 100),
)

QUICK = Config(
    quick=True, sim_sizes=(10,), sim_n=10, periods=5, baseline_periods_large=2,
    dense_periods=2, large_p=1000, reference_max_size=400, dense_max_size=400,
    hold_divisions=10, repeats=1, baseline_repeats=1,
    design_p=(10, 20, 40), design_ring_p=(10, 20), design_p_n=6, design_n=(4, 6, 8),
    design_n_p=10, certificate_max_size=60, direct_max_size=0, mc_runs=8, mc_duration=0.5,
    flop_batches=(("paper", 64),), memory_case=(20, 6, 5), mc_large_runs=40,
    mc_large_duration=0.5, mc_network=(10, 4),
)
