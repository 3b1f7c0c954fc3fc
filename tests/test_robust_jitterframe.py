"""Jitter in the receivers' event frames (robust.jitterframe): sound, tight, nominal at 0."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sla
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from helpers import designed_or_skip, oscillator_ring
from multihop import certify, design, example_scenario
from multihop.errordyn import error_dynamics
from multihop.examples import triple_integrator, unstable_ring
from multihop.exceptions import CertificateError
from multihop.model import Agent, DesignSpec, Network, Plant, Scenario
from multihop.robust import Imperfections, certify_robust, search
from multihop.robust.jitterframe import frame_constants, frame_partition
from multihop.robust.jitterhead import head_kappa, round_maps
from multihop.robust.search import run_schedule


def _fusion(A, sensors, fusion=1, period=0.1, rate=1.0, name="fusion"):
    """``sensors`` agents that each observe the whole state (rows of ``C``), ``fusion`` blind
    agents, each hearing every sensing agent: the messages read hop 0 (it never jumps)."""
    n = A.shape[0]
    agents = [Agent(f"s{k + 1}", C) for k, C in enumerate(sensors)]
    agents += [Agent(f"f{k + 1}", np.zeros((0, n))) for k in range(fusion)]
    edges = tuple((f"s{k + 1}", f"f{m + 1}") for k in range(len(sensors)) for m in range(fusion))
    return Scenario(Plant(A), tuple(agents), Network(edges, period), DesignSpec(rate), name=name)



_OSC = np.array([[0.0, 1.0], [-1.0, 0.0]])


@pytest.fixture(scope="module")
def oscillator():
    return design(_fusion(_OSC, [[[1.0, 0.0]]], name="oscillator"))


def _ring(p=3):
    """Every hop 2 reads the sender's hop 1, around the ring (a cycle of reads of jumping
    hops): :func:`helpers.oscillator_ring`."""
    return oscillator_ring(p)


def test_partition_of_the_paper_example_is_a_chain_of_reads():
    fp = frame_partition(error_dynamics(design(example_scenario("paper"))))
    assert fp.applies
    # names, not positions: '2' reads the jumping hop 1 of '1', '4' that of '3'
    assert [[fp.names[j] for j in r] for r in fp.reads] == [[], ["1"], [], ["3"]]
    assert [fp.names[k] for k in fp.order] == ["1", "3", "2", "4"]


def test_partition_refuses_a_cycle_of_reads():
    ed = error_dynamics(design(_ring(3)))
    fp = frame_partition(ed)
    assert not fp.applies
    assert fp.reason.startswith("messages read jumping hops around a cycle of agents ('1'"
                                " reads '3' reads '2' reads '1')")
    assert "firing order" in fp.reason
    with pytest.raises(CertificateError, match="event-frame route does not apply"):
        frame_constants(ed, 0.01, 1.0)


@pytest.mark.slow  # ~7 s: the block certificate and the component frames of a ring
def test_a_cycle_of_reads_refuses_the_event_frame_with_a_note():
    """The agents' reads cycle: the event frame does not apply (a note); the ring's parts'
    reads do not cycle, so the component frames (robust.jittersplit) certify it."""
    obs = design(_ring(3))
    cert = certify_robust(obs, jitter=0.01)
    assert cert.details.source == "component frames"
    assert cert.kappa <= certify_robust(obs, jitter=0.01, period_map=False).kappa
    assert any("event-frame route (robust.jitterframe) does not apply: messages read" in n
               for n in cert.notes)


def test_partition_of_fusion_networks(oscillator):
    fp = frame_partition(error_dynamics(oscillator))
    assert fp.applies
    assert fp.names == ("f1",)
    assert fp.flowing.size == 2
    two = design(_fusion(_OSC, [[[1.0, 0.0]], [[0.0, 1.0]]], fusion=2))
    fp2 = frame_partition(error_dynamics(two))
    assert fp2.applies
    assert fp2.names == ("f1", "f2")
    assert sum(r.size for r in fp2.jumping) + fp2.flowing.size == error_dynamics(two).size


def test_one_timer_limit_is_the_nominal_certificate(oscillator):
    """jitter 1e-6: every constant within 1.1x of the nominal exact rung (small network)."""
    nom = certify(oscillator)
    fc = frame_constants(error_dynamics(oscillator), 1e-6, nom.rate)
    assert fc.receivers == 1
    for got, ref in ((fc.kappa, nom.kappa), (fc.gamma_c, nom.gamma_c),
                     (fc.gamma_d, nom.gamma_d)):
        assert 0.5 * ref < got <= 1.1 * ref
    # the bound holds on the nominal run itself
    T = oscillator.period
    ed = error_dynamics(oscillator)
    e0 = ed.from_eps(np.eye(ed.size))
    t, logs, _, _ = run_schedule(oscillator, e0, lambda i, k: T, None, 60 * T)
    # worst transient over the basis starts <= the certified kappa (norm of the matrix >= col)
    assert float(np.exp(logs + nom.rate * t[None]).max()) <= fc.kappa


@pytest.mark.slow  # ~8 s: 9 states, a fine s grid (fast local observers)
def test_limit_on_the_triple_integrator_and_the_gain_against_the_blocks():
    obs = design(triple_integrator())
    nom = certify(obs)
    ed = error_dynamics(obs)
    fc = frame_constants(ed, 1e-6, nom.rate)
    for got, ref in ((fc.kappa, nom.kappa), (fc.gamma_c, nom.gamma_c),
                     (fc.gamma_d, nom.gamma_d)):
        assert 0.5 * ref < got <= 1.1 * ref
    cert = certify_robust(obs, jitter=0.02)
    assert cert.details.source == "event frame"
    assert cert.rate == pytest.approx(nom.rate)
    assert cert.details.gamma_motion == 0.0
    blocks = certify_robust(obs, jitter=0.02, period_map=False)
    assert cert.kappa < blocks.kappa / 100
    found = search(obs, Imperfections(jitter=0.02), cert.rate, periods=60, starts=2)
    assert found.kappa <= cert.kappa <= 10 * found.kappa
    assert cert.rate <= found.decay


@pytest.mark.slow  # ~40 s: four receivers, two of them reading the others' jumping hop 1
def test_paper_example_through_the_chain_of_reads():
    obs = design(example_scenario("paper"))
    cert = certify_robust(obs, jitter=0.02)
    assert cert.details.source == "event frame"
    assert cert.rate == pytest.approx(certify(obs).rate)
    found = search(obs, Imperfections(jitter=0.02), cert.rate, periods=60, starts=2)
    assert found.kappa <= cert.kappa <= 10 * found.kappa
    blocks = certify_robust(obs, jitter=0.02, period_map=False)
    assert cert.kappa < blocks.kappa / 5
    assert cert.gamma_c <= blocks.gamma_c
    assert cert.gamma_d <= blocks.gamma_d


def _schedules(T, eps, p, seed):
    """Interval schedules of the declared set (first interval included): extremes, random."""
    rng = np.random.default_rng(seed)
    ext = rng.choice([-1.0, 1.0], size=(p, 400))
    uni = rng.uniform(-1.0, 1.0, size=(p, 400))
    return [lambda i, k: T - eps, lambda i, k: T + eps,
            lambda i, k: T + eps * (1 if (k + i) % 2 else -1),
            lambda i, k: T + eps * float(ext[i, k % 400]),
            lambda i, k: T + eps * float(uni[i, k % 400])]


@st.composite
def _fusion_cases(draw):
    if draw(st.integers(0, 2)) == 0:  # a relay path: a chain of reads of jumping hops
        from multihop.examples import relay_path

        p = draw(st.integers(3, 4))
        eps = draw(st.sampled_from([1e-6, 1e-3, 0.01, 0.02]))
        return relay_path(p, period=0.1, rate=1.0), eps, p
    n = draw(st.integers(2, 3))
    seed = draw(st.integers(0, 10_000))
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n)) * 0.8
    sensors = [rng.standard_normal((1, n)) for _ in range(draw(st.integers(1, 2)))]
    fusion = draw(st.sampled_from([1, 2, 2]))
    eps = draw(st.sampled_from([1e-6, 1e-3, 0.01, 0.02]))
    return _fusion(A, sensors, fusion=fusion, rate=0.5, name=f"random{seed}"), eps, seed


@pytest.mark.slow  # ~1-2 min: certificates and exact simulations on random networks
# (fusion: one receiver, two receivers on flowing messages; relay paths: chains of reads)
@settings(max_examples=5, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(case=_fusion_cases())
def test_no_schedule_beats_the_event_frame_bound(case):
    sc, eps, seed = case
    obs = designed_or_skip(sc)
    ed = error_dynamics(obs)
    assert frame_partition(ed).applies
    rate = certify(obs).rate
    try:
        fc = frame_constants(ed, eps, rate)
    except CertificateError:
        return  # no contraction at this rate: the route refuses, nothing claimed
    T, p = obs.period, sc.p
    rng = np.random.default_rng(seed)
    e0 = rng.standard_normal((3, p, sc.n))
    e0 /= np.linalg.norm(e0.reshape(3, -1), axis=1)[:, None, None]
    worst = 0.0
    for iv in _schedules(T, eps, p, seed):
        t, logs, _, _ = run_schedule(obs, e0, iv, None, 60 * T)
        worst = max(worst, float(np.exp(logs + rate * t[None]).max()))
    assert worst <= fc.kappa
    found = search(obs, Imperfections(jitter=eps), rate, periods=40, starts=2, seed=seed)
    assert found.kappa <= fc.kappa
    assert rate <= found.decay * (1 + 1e-9) or math.isinf(found.decay)
    assert fc.gamma_c > 0
    assert fc.gamma_d > 0


# -- several receivers, small jitter: the synchronised head (robust.jitterhead) ----------

_WORD = ((1, 1), (0, 1), (1, 1), (0, 1), (0, 0), (0, 0), (1, 0), (0, 0))
"""Per round, per pair (sender '1' -> reader '2', '3' -> '4'): 1 where the sender fires
just before its reader (the reader reads its jumped hop 1), 0 where both fire together: a
word of firing orders found by a beam search over the switched system of a round."""


def test_round_maps_of_the_paper_example():
    ed = error_dynamics(design(example_scenario("paper")))
    fp = frame_partition(ed)
    rm = round_maps(np.asarray(ed.full.J_eps), ed.full.agent_order, fp.receivers)
    J = np.asarray(ed.full.J_eps)
    # two readers, each firing with its sender or after it: four maps, the nominal among them
    assert rm.full.shape[0] == 4
    assert sum(np.array_equal(M, J) for M in rm.full) == 1
    # the prefixes start at the identity and end at every full map
    assert any(np.array_equal(W, np.eye(J.shape[0])) for W in rm.prefixes)
    assert all(any(np.array_equal(M, W) for W in rm.prefixes) for M in rm.full)
    assert rm.segment >= max(np.linalg.norm(M, 2) for M in rm.full)


def test_head_refuses_where_the_windows_overlap():
    ed = error_dynamics(design(example_scenario("paper")))
    fp = frame_partition(ed)
    args = (np.asarray(ed.full.A_eps), np.asarray(ed.full.J_eps), ed.full.agent_order,
            fp.receivers, ed.design.period)
    # (2 H + 1) eps < T leaves fewer than MIN_ROUNDS rounds at jitter 0.02 (T = 0.1)
    assert head_kappa(*args, 0.02, 1.0, 10.0) is None
    assert head_kappa(*args, 1e-6, -0.5, 10.0) is None       # a negative rate
    assert head_kappa(*args, 1e-6, 1.0, math.inf) is None    # no tail
    # fast modes against the window: the perturbation bound overflows, the head stands down
    # (a CI run found an OverflowError here: T = 10 s, modes at 20 rad/s, jitter 0.5)
    A = np.asarray(ed.full.A_eps)
    assert head_kappa(A * 1e4, *args[1:], 1e-4, 1.0, 10.0) is None


@pytest.mark.slow  # ~10 s: the head over 50 rounds, 4 firing orders, exact simulations
def test_several_receivers_limit_of_kappa_and_the_firing_orders():
    """Paper example (four receivers, two reading the others' jumping hop 1) at jitter 1e-6:
    kappa within 1.1x of the nominal certificate, the rate the nominal one; the exact
    simulator, with a word of firing orders realised by offsets of 1e-7, goes above the
    nominal system's own transient and stays below the bound."""
    obs = design(example_scenario("paper"))
    nom = certify(obs)
    ed = error_dynamics(obs)
    fc = frame_constants(ed, 1e-6, nom.rate)
    assert fc.head_rounds > 0
    assert fc.rate == nom.rate
    assert nom.kappa <= fc.kappa <= 1.1 * nom.kappa
    cert = certify_robust(obs, jitter=1e-6)
    assert cert.details.source == "event frame"
    assert cert.kappa == pytest.approx(fc.kappa)
    assert cert.rate == pytest.approx(nom.rate)
    # gamma_C: each receiver's gain from its one-timer system with the flowing coordinates
    # it reads (within 1.1x of the nominal); gamma_D stays the chain of reads', above the
    # nominal as it must be (test_robust_gainsearch: the rounds unpaired by the drift)
    assert cert.gamma_c <= 1.1 * nom.gamma_c
    assert cert.gamma_d >= nom.gamma_d
    # the firing-order word, realised: sender k fires 1e-7 before its reader where 1
    T, d = obs.period, 1e-7
    senders = {0: 0, 2: 1}                               # agent position -> pair

    def off(i, k):
        w = _WORD[k - 1] if 1 <= k <= len(_WORD) else (0, 0)
        return -d * w[senders[i]] if i in senders else 0.0

    def iv(i, k):
        return T + off(i, k + 1) - off(i, k)

    ful = ed.full
    A, J = np.asarray(ful.A_eps), np.asarray(ful.J_eps)
    E_T = sla.expm(A * T)

    def jump(group):
        M = np.eye(A.shape[0])
        for i in group:
            M[ful.agent_order[i]] = J[ful.agent_order[i]]
        return M

    P = np.eye(A.shape[0])          # the word's product, for its worst start
    for w in _WORD:
        first = [s for s, c in zip((0, 2), w, strict=True) if c]
        P = jump([i for i in range(4) if i not in first]) @ jump(first) @ E_T @ P
    Os = [sla.expm(A * s) for s in np.arange(32) * T / 32]
    O = max(Os, key=lambda O: np.linalg.norm(O @ P, 2))
    x0 = np.linalg.svd(O @ P)[2][0]
    t, logs, _, _ = run_schedule(obs, ed.from_eps(x0[None]), iv, None, 10 * T)
    worst = float(np.exp(logs + nom.rate * t[None]).max())
    # the nominal system's own worst transient (exact powers of its period map, same grid)
    Q = J @ E_T
    nominal_exact = max(math.exp(nom.rate * (k * T + a * T / 32))
                        * np.linalg.norm(Os[a] @ np.linalg.matrix_power(Q, k), 2)
                        for k in range(40) for a in range(32))
    assert worst > nominal_exact          # the limit is the switched system, not the nominal
    assert worst <= fc.kappa
    found = search(obs, Imperfections(jitter=1e-6), nom.rate, periods=60, starts=2)
    assert found.kappa <= fc.kappa


@pytest.mark.slow  # ~5 s: three receivers, a chain of two reads
def test_several_receivers_limit_on_a_relay_path():
    """A relay path of four agents (each reads the jumping hop of the one before: reads
    chained twice) at jitter 1e-6: kappa and gamma_C within 1.1x of the nominal
    certificate, and no schedule of the search above kappa."""
    from multihop.examples import relay_path

    obs = design(relay_path(4, period=0.1, rate=1.0))
    nom = certify(obs)
    ed = error_dynamics(obs)
    assert len(frame_partition(ed).receivers) == 3
    fc = frame_constants(ed, 1e-6, nom.rate)
    assert fc.head_rounds > 0
    assert nom.kappa <= fc.kappa <= 1.1 * nom.kappa
    assert fc.gamma_c <= 1.1 * nom.gamma_c
    found = search(obs, Imperfections(jitter=1e-6), nom.rate, periods=60, starts=2)
    assert found.kappa <= fc.kappa


def _unstable():
    """The benchmark's unstable plant (0.4 +- 1.5j, 0.2), T = 0.25: three receivers, '1'
    reads the jumping hop of '3', which reads that of '2'."""
    return unstable_ring()


@pytest.mark.slow  # ~5 s: the event frame and the block certificate at jitter 0.12
def test_read_couplings_through_the_products_give_the_gain():
    """Each read enters through ``B = J[J_i, J_j]`` and the reader's own products applied to
    ``B`` (not ``|B|`` times their norms): on the unstable plant the event frame's
    ``gamma_C`` is then the certificate's, below the block one."""
    obs = design(_unstable())
    ed = error_dynamics(obs)
    fp = frame_partition(ed)
    assert [[fp.names[j] for j in r] for r in fp.reads] == [["3"], [], ["2"]]
    cert = certify_robust(obs, jitter=0.12)
    blocks = certify_robust(obs, jitter=0.12, period_map=False)
    assert cert.details.sources["gamma_c"] in ("event frame", "component frames")
    # (with |B| times the reader's sums it was about half the block one)
    assert cert.gamma_c < blocks.gamma_c / 4
    assert cert.kappa <= blocks.kappa
