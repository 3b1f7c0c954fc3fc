"""Written explanations quoted by ``RESULTS.md``: why a target is missed, what would fix it.

Placeholders (``{eng_pp}`` ...) are filled with the measured numbers by
:func:`benchmarks.report.render`, so the text always quotes the current run.
"""

from __future__ import annotations

__all__ = ["NOTES", "PROPOSALS"]

#: per target key prefix (see :mod:`.targets`), why a miss is a miss
NOTES = {
    "solve_ivp_solve_ivp": (
        "The engine does one exact step per period (noise-free) or per hold step; each"
        " step is a handful of batched n x n products, about the work of one or two"
        " evaluations of the vectorised right-hand side. RK45 at rtol 1e-8 needs few steps"
        " on this smooth linear flow: on regular3-100, 11 steps and 68 right-hand-side"
        " evaluations per 0.1 s period noise-free, 26 evaluations per 0.01 s hold step with"
        " noise (profiled with `sol.nfev`). So the measured gap is {rk_pp} ms against"
        " {eng_pp} ms per period noise-free and {rk_pp_noisy} against {eng_pp_noisy} ms with"
        " noise, at 3 to 7 orders of magnitude better accuracy. An engine with no Python"
        " overhead at all (one flow and one jump per period at the cost of 3-4 evaluations)"
        " would be bounded near 20x noise-free and 10x with noise: 100x against a"
        " *vectorised* solve_ivp cannot be reached by a faster implementation, only"
        " against a weaker baseline. Against the literal stacked formulation (one dense"
        " matrix for the whole network, the `RK45 dense` column, measured where it fits in"
        " memory) {dense_phrase}."
    ),
    "solve_ivp_dense": (
        "Against the dense stacked matrix (memory-bound matrix-vector products of size"
        " n (p + 1), 68 per period) the engine is {dense_min}x to {dense_max}x faster on the"
        " four 100-agent cases; the worst case falls short because the engine's own cost per"
        " period there is mostly event-loop overhead (see the Euler note); proposals 3 and 4"
        " below address it. The baseline itself cannot run on 1000 agents (3.2 GB per"
        " matrix)."
    ),
    "euler": (
        "Euler's error is O(1) in every case (its forward step amplifies the undamped and"
        " unstable modes: 0.15 to 0.36 after 100 periods), the engine's at rounding level,"
        " more than 1e12 times smaller; Euler at an error even 1e4 times the engine's would"
        " need steps far below 1e-6 s. The speed part holds for small networks noise-free"
        " (2 to 5x) and fails elsewhere. With noise the hold step equals Euler's step"
        " (h = dt = 0.01): both take the same number of steps, and an engine step is three"
        " batched `einsum` products plus the event loop against Euler's one right-hand side"
        " (regular3-100: {eng_pp_noisy} ms per period against {eu_pp_noisy} ms). Noise-free"
        " on 100 agents ({eng_pp} against {eu_pp} ms per period) the engine's setup is 15 ms"
        " (discretisation, jump matrices; 0.15 ms per period over 100 periods) and its loop"
        " 0.4 ms per period, of which the arithmetic (one flow, one jump over 300 edges) is"
        " under half: the rest is the event loop handling 100 exchange events per period"
        " one by one (heap entries, `Instant`, message batches). Proposals 3 and 4 below"
        " address both."
    ),
    "growth_vs_p_ring": (
        "On a directed ring the hop depth grows like p (information travels p (k-1)/k"
        " hops), and the hop iteration of `decompose` (exponent {ring_dec}) visits every agent"
        " in every round until the fixed point: O(p * depth) = O(p^2) basis extensions."
        " `design` (exponent {ring_gains}) likewise loops over every hop 1..l_i of every"
        " agent, creating O(p^2) mostly empty `ConsensusGain` objects (850,500 on a 1000-ring"
        " with n = 20). On random 3-regular graphs (depth ~ log p) the same code grows"
        " like p^{reg_dec} / p^{reg_gains}. Fix proposed below (work lists / skipping empty"
        " hops, in decomposition.py and design.py, not owned by this change)."
    ),
    "growth_vs_p_regular3": (
        "See the measured exponents: the hop depth of a random 3-regular graph grows like"
        " log p, which adds a logarithmic factor to the decomposition."
    ),
    "flops": (
        "`Discretisation.flow` uses `numpy.einsum(\"pab,rpb->rpa\")`, whose C loop does not"
        " call BLAS: {flow_gf} GFlop/s against {mm_gf} GFlop/s for a matrix product of the"
        " same flop count. The same products through `numpy.matmul` on the runs-as-rows"
        " layout (`benchmarks/proposals.py`) reach {prop_gf} GFlop/s ({prop_frac} of the"
        " matmul rate), {prop_phrase}; it is not applied because batch runs would"
        " then equal single runs only as long as OpenBLAS's dgemm orders each row's sums"
        " independently of the number of rows (true for this machine's kernel, checked in"
        " (c), not guaranteed for others)."
    ),
    "montecarlo": (
        "A batch still draws every run's noise from that run's own generator (the seeding"
        " contract), and that cost is per run."
    ),
    "memory": (
        "The peak is reached at the end, when the per-record lists of states are stacked"
        " into the (K, p, n) arrays and `Trajectory` copies them once more (three copies of"
        " the stored trajectory at once), on top of the noise chunks; see (d) and proposal"
        " 5."
    ),
}

#: the profiles and proposals section (measured numbers filled in)
PROPOSALS = """\
Profiles (cProfile, this machine) of the engine, and what would make it faster.
Items 1 and 2 are applied (in `src/multihop/simulation/engine.py` and `runner.py`);
the rest are proposals.

1. **Applied: `ObserverMatrices.from_design` skips empty hops.** On deep rings almost
   every `N_{{i,j,r}}` is 0 x k (the agent gains nothing at that hop); forming
   `W_{{i,r}} N W_{{j,r-1}}^T` for them cost 5.9 s of every `simulate` call on the
   1000-ring (850,500 gains). Skipping them leaves the result bitwise unchanged.
2. **Applied: one discretisation per hold step, not per rounding of it.** The steps
   between hold instants were differences of rounded offsets (`o_(m+1) - o_m`), which
   differ in the last bits, so a period with q hold steps computed q exponentials of
   the `(p, 3n + m, 3n + m)` stack (scipy's `expm` loops over the p matrices): on
   1000 agents with h = T/10 that was 4 of the 6.4 s of a 20-period run, with the
   default h = T/100 about 40 s of setup. `runner._Integrator._step` now takes a step
   within `clock.tol` of `q h` as exactly `q h` (the clock already treats instants
   that close as one); the `expm's` column of (a) shows one per run, and the errors
   against the stacked expm stay at rounding level.
3. **Proposed: BLAS products in `Discretisation.flow`** (prototype
   `benchmarks/proposals.py`, measured in (c) and (d)): {prop_gf} against {flow_gf}
   GFlop/s at large batch ({prop_frac} of the matmul rate), Monte Carlo batch
   {mc_prop}x faster. Costs the guarantee that batched runs equal single runs
   *bitwise* on every BLAS kernel (they agree bitwise on this machine's); the same
   applies to the jump's `einsum("eab,reb->rea")`.
4. **Proposed: fewer Python objects per instant** (`events.Timeline`: one heap entry per
   agent per period, one `Instant` per instant; `runner._loop`: per-step noise look-ups
   and record lists). Noise-free, the loop overhead is comparable to the arithmetic up to
   p = 100; a per-period fast path (all agents fire together, no samples in between)
   would remove most of it.
5. **Proposed: batched noise draws.** In a Monte Carlo batch every run draws its own
   noise chunk from its own generator (a Python loop over runs, about a third of the
   batched time on the paper example); keeping the seeding contract, the draws of
   Gaussian / ball noise can be vectorised per run chunk but not across runs. Also the
   final `np.stack` of the records and the copy in `Trajectory.__post_init__` each touch
   the whole (runs, K, p, n) array once more.
6. **Proposed: work lists in `decompose` and no empty gains in `design`** (rings): only
   agents with an in-neighbour that gained directions in the last round need a new basis
   extension, which makes the hop iteration O(p n) extensions instead of O(p * depth);
   `design` can skip hops with `n_{{i,r}} = 0` without changing any gain.
7. **Does not scale, by construction:** `error_dynamics` (dense `n p x n p` A_eps, J_eps
   and `n p x E n` S: 9.6 GB for 1000 agents, n = 20) and the certificates built on it
   (`lyapunov`: `solve_discrete_lyapunov` O((n p)^3); `direct`: dense transition
   matrices). They are measured while n p <= the cap in (b).
"""
