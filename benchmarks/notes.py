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
        " four 100-agent cases (see the issue 15 notes for what bounds the engine's side)."
        " The baseline itself cannot run on 1000 agents (3.2 GB per matrix)."
    ),
    "euler": (
        "Euler's error is O(1) in every case (its forward step amplifies the undamped and"
        " unstable modes: 0.15 to 0.36 after 100 periods), the engine's at rounding level,"
        " more than 1e12 times smaller. Speed: see the issue 15 note on Euler."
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
        "The flow now runs on BLAS (`multihop.simulation.kernels.BlasKernels`):"
        " {prop_gf} GFlop/s for one held-noise step at large batch against {flow_gf} for the"
        " einsum kernel (`deterministic=True`), {prop_frac} of a square product of equal"
        " flops ({mm_gf} GFlop/s). One step is a batch of p small products"
        " `(R, n + m) @ (n + m, n)` plus one `(R, 2n) @ (2n, p n)`: at n = 20 a BLAS call"
        " on 20 x 20 blocks cannot reach the rate of a square product with N in the"
        " hundreds (the `matmul same shapes` column is its ceiling). Ten hold steps"
        " composed into one map run at {composed_gf} GFlop/s."
    ),
    "montecarlo": (
        "The batch and the loop both draw every run's noise from that run's own generator"
        " (the seeding contract), and since issue 15 that per-run cost dominates the batch:"
        " profile of a batch of 200 runs (10 s, h = 0.001, cProfile): the draws"
        " (`disturbances._Noise.draw`, 16,200 calls of about 100 us) 1.6 of 3.2 s, the"
        " records' stack and copy 0.7 s, the fused loop and its kernels 0.6 s. The single"
        " runs of the loop got about twice as fast as before (one composed map per 5 hold"
        " steps of this 4-agent network), so the ratio fell although both sides are faster"
        " than in issue 5; batched draws (proposal 5) would restore it."
    ),
    "memory": (
        "The peak is reached at the end, when the per-record lists of states are stacked"
        " into the (K, p, n) arrays and `Trajectory` copies them once more (three copies of"
        " the stored trajectory at once), on top of the noise chunks; see (d) and proposal"
        " 5."
    ),
    "i15_dense": (
        "The dense stacked solve_ivp spends {rk_pp} ms (vectorised) to 55 ms (dense) per"
        " period; the engine {eng_pp} ms noise-free. Where a ratio falls short of 200x"
        " it is the engine's per-period cost, see the note on the vectorised baseline."
    ),
    "i15_vectorised": (
        "Worst case: {vec_worst}. The engine's time in (a) is a whole 100-period call,"
        " which includes the fixed cost of a call (settings, streams, generators, the"
        " result: about 1.5 ms, profiled) and runs while other sessions load the machine."
        " The marginal cost of a noise-free period on regular3-100 in (d) is"
        " {period_us_1} us, {over_ideal_1}x the time its flops take at the batched-matmul"
        " rate of single-row products ({ideal_us_1} us); against that period the"
        " vectorised solve_ivp ratio is {rk_over_marginal}x. A period is one flow and one"
        " jump: a batch of p = 100 products `(1, n) @ (n, n)`, one `(1, n) @ (n, p n)`, a"
        " gather of the in-neighbours and p products `(1, (d + 1) n) @ ((d + 1) n, n)`; at"
        " one run these are BLAS calls on single rows, bounded by the call rate (about"
        " 0.1-0.25 us per row product), not the flop rate. Profile of a 1000-period run"
        " (cProfile): the jump kernel about 45 %, the flow kernel 25 %, the fused loop's"
        " Python (instants, records, counters) 20 %. RK45 needs 68 cheap right-hand-side"
        " evaluations per period here (sparse products), so 20x means an engine period"
        " worth 3.4 evaluations: reached by the marginal period, not by a 100-period call"
        " on a loaded machine. With noise the engine steps the 10 hold steps one by one at"
        " one run on 100 agents (a composed map is a 3.5 MB block there, slower than the"
        " steps)."
    ),
    "i15_euler": (
        "Slowest case: {euler_worst}. With noise Euler (dt = h) and the engine take the"
        " same number of steps; an Euler step is one sparse matrix-vector product, a"
        " single scipy call of a few microseconds on small networks. The engine at one run"
        " spends per hold instant 3-8 us of Python in the fused loop (two stream look-ups,"
        " the pending step, the hold bookkeeping) even when ten hold steps are applied as"
        " one composed map (paper, p = 10); profile of the paper's noisy 100-period call"
        " (cProfile): the fused loop's own Python about 20 %, `sup |d|` bookkeeping 25 %"
        " (batched since, 32 hold steps at a time), the kernels 25 %, the stream look-ups"
        " and records the rest. On 100 and 1000 agents with noise the hold step is a"
        " memory-bound product with the shared block `[Bx_i, Bd0_i]` (2n x p n, 6.4 MB at"
        " p = 1000) read once per hold step, as Euler reads its sparse matrix: both are"
        " bounded by the same memory traffic. Noise-free the engine is 2-10x faster than"
        " Euler (one step per period). The accuracy part holds everywhere (rounding level"
        " against O(1))."
    ),
    "i15_flops": (
        "At 100 runs a noise-free period is {period_gf_R} GFlop/s, {frac_R} of a square"
        " product of equal flops ({square_gf_R} GFlop/s), against {same_gf_R} GFlop/s for"
        " `matmul` at the flow's own shapes `(p, R, n) @ (p, n, n)`: the products are"
        " 100 x 20 by 20 x 20 (flow) and 100 x 80 by 80 x 20 (jump), whose BLAS rate is"
        " well below a square product's; the single held-noise flow step alone reaches 33 %"
        " of the square rate and ten composed hold steps 75 % ((d), first table). The rest"
        " of a period is memory traffic: the gather of the in-neighbours (a copy of 4x the"
        " state), the strided addition of the shared product, the records."
    ),
    "i15_ideal": (
        "See the note on the vectorised baseline: at one run the products are single"
        " rows, bounded by the BLAS call rate."
    ),
    "i15_growth": (
        "The sweep is over short runs (100 periods), so the fixed cost of a call weighs on"
        " the small networks and flattens the fit."
    ),
    "i15_mc": (
        "A chunk's working memory is estimated by `chunk_runs` (noise blocks drawn 256"
        " indices ahead, twice while stacked; state temporaries; the run's generators);"
        " the peak above that is what the estimate misses, see `results.json`"
        " (`montecarlo.large`)."
    ),
}

#: the profiles and proposals section (measured numbers filled in)
PROPOSALS = """\
Profiles (cProfile, this machine) of the engine, and what would make it faster.
Items 1 to 4 are applied (in `src/multihop/simulation/`); the rest are proposals.

1. **Applied: `ObserverMatrices.from_design` skips empty hops.** On deep rings almost
   every `N_{{i,j,r}}` is 0 x k (the agent gains nothing at that hop); forming
   `W_{{i,r}} N W_{{j,r-1}}^T` for them cost 5.9 s of every `simulate` call on the
   1000-ring (850,500 gains). Skipping them leaves the result bitwise unchanged.
2. **Applied: one discretisation per hold step, not per rounding of it.** The steps
   between hold instants were differences of rounded offsets (`o_(m+1) - o_m`), which
   differ in the last bits, so a period with q hold steps computed q exponentials of
   the `(p, 3n + m, 3n + m)` stack (scipy's `expm` loops over the p matrices): on
   1000 agents with h = T/10 that was 4 of the 6.4 s of a 20-period run, with the
   default h = T/100 about 40 s of setup. `RunPlan.step` (simulation/plan.py) now takes a step
   within `clock.tol` of `q h` as exactly `q h` (the clock already treats instants
   that close as one); the `expm's` column of (a) shows one per run, and the errors
   against the stacked expm stay at rounding level.
3. **Applied (issue 15): BLAS kernels** (`multihop.simulation.kernels`): the flow as
   `matmul` on runs-as-rows views, `[xhat_i, d_i]` in one product and the input shared
   by every agent in one `(R, 2n) @ (2n, p n)`; the jump as one product per agent over
   its stacked in-neighbours (`[I - sum_j G_ij, G_i1, ..., G_id]`). Batched runs equal
   single runs to rounding (BLAS sums in an order that depends on the number of rows:
   `dgemv` for one row, other blockings from inner dimensions of a few hundred on);
   `deterministic=True` keeps the einsum kernels and the bitwise guarantee. Monte
   Carlo batch {mc_prop}x faster than the loop.
4. **Applied (issue 15): the fused synchronous path** (`multihop.simulation.fused`):
   with no jitter and no delay, no heap and no per-agent events; the instants of a
   period window are computed once and reused, flows are pending until a record or a
   jump needs the state, and consecutive hold steps are one composed map (large
   batches, or small networks). Noise-free on regular3-100 the event queue took
   {events_pp_free} ms per period, {events_x_free}x the fused path; with noise
   {events_pp_noisy} ms, {events_x_noisy}x. The matrices and exponentials are cached per
   design (`ObserverMatrices.cached`), so repeated calls skip the setup.
5. **Proposed: batched noise draws** (`disturbances.py`, not owned by issue 15). With
   the engine faster, the draws dominate large Monte Carlo batches: profile of 200 runs
   of the paper example (10 s, h = 0.001, cProfile): `_Noise.draw` 1.6 of 3.2 s (16,200
   calls, about 100 us each for 256 x 4 numbers: masks, norms, scalings), the records'
   `np.stack` and `Trajectory` copy 0.7 s, the fused loop and its kernels 0.6 s.
   Keeping the seeding contract, the raw normals must come from each run's generator,
   but the masking and scaling can be done once for the whole chunk of runs (same
   values, 3-5x fewer calls); the records can be written into preallocated arrays.
6. **Proposed: work lists in `decompose` and no empty gains in `design`** (rings): only
   agents with an in-neighbour that gained directions in the last round need a new basis
   extension, which makes the hop iteration O(p n) extensions instead of O(p * depth);
   `design` can skip hops with `n_{{i,r}} = 0` without changing any gain.
7. **Dense by construction, and why that no longer limits the certificate:** the
   `lyapunov` (`solve_discrete_lyapunov`, O((n p)^3)) and `direct` (dense transition
   matrices, `n p <= 2000`) rungs. `error_dynamics` is sparse (CSR; dense matrices
   only on request below `n p = 4000`), and the sparse `cascade` rung certifies any
   size (section (e)).
"""
