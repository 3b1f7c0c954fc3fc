"""Component frames (robust.jittersplit): sound against exact simulation, tight, nominal at 0."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sla
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from helpers import designed_or_skip
from multihop import certify, design
from multihop.errordyn import error_dynamics
from multihop.examples import unstable_ring
from multihop.exceptions import CertificateError
from multihop.robust import Imperfections, certify_robust, search
from multihop.robust.jitterframe import frame_constants, frame_partition
from multihop.robust.jittersplit import components, image_norms, input_coefficient
from multihop.robust.search import run_schedule

from .helpers import oscillator_ring


def _unstable(sigma=0.4, omega=1.5, third=0.2, period=0.25, rate=0.5):
    """The unstable plant of ``benchmarks/robust.py``
    (:func:`multihop.examples.unstable_ring`): agent '3' learns x3 at hop 1 and (x1, x2) at
    hop 2, two parts of its error that no flow or jump couples."""
    return unstable_ring(sigma, omega, third, period=period, rate=rate)


@pytest.fixture(scope="module")
def unstable():
    return design(_unstable())


# -- the pieces ---------------------------------------------------------------------------

def test_components_split_only_what_nothing_couples():
    rng = np.random.default_rng(3)
    for _ in range(20):
        N = 7
        groups = rng.integers(0, 3, size=N)
        mask = groups[:, None] == groups[None, :]
        A = rng.standard_normal((N, N)) * mask * (rng.random((N, N)) < 0.5)
        J = np.eye(N) + rng.standard_normal((N, N)) * mask * (rng.random((N, N)) < 0.5)
        rows = np.arange(N)
        parts = components(A, J, rows)
        assert sorted(np.concatenate(parts).tolist()) == rows.tolist()
        for a, pa in enumerate(parts):
            for pb in parts[a + 1:]:   # no flow and no jump between two components
                for M in (A, J):
                    assert not np.any(M[np.ix_(pa, pb)])
                    assert not np.any(M[np.ix_(pb, pa)])
            # ... and each one connected (it does not split further)
            sub = (A[np.ix_(pa, pa)] != 0) | (J[np.ix_(pa, pa)] != 0)
            reach = np.eye(pa.size, dtype=bool) | sub | sub.T
            for _ in range(pa.size):
                reach = (reach.astype(int) @ reach.astype(int)) > 0
            assert reach.all()


def test_image_norms_bound_the_exact_image_on_each_window():
    rng = np.random.default_rng(1)
    AF = rng.standard_normal((3, 3)) - 3 * np.eye(3)
    AF[0, 1] = 6.0                            # strongly non-normal, as local observers are
    H = rng.standard_normal((2, 3))
    T, eps, r = 0.25, 0.12, 0.5
    h = image_norms(AF, H, T, eps, r)
    for k in range(1, 30):
        ts = np.linspace(k * (T - eps), k * (T + eps), 301)
        exact = max(math.exp(r * t) * np.linalg.norm(H @ sla.expm(AF * t), 2) for t in ts)
        assert exact <= h[k - 1] <= exact * 1.05 + 1e-12


def test_input_coefficient_bounds_every_admissible_sum():
    rng = np.random.default_rng(2)
    for _ in range(30):
        K = int(rng.integers(1, 4))
        q = float(rng.uniform(0.2, 0.95))
        kap = list(rng.uniform(0.5, 2.0, size=2 * K))
        M = int(rng.integers(3, 12))
        h = rng.uniform(0.0, 1.0, size=M + 3)
        hb = list(rng.uniform(0.0, 1.2, size=M))
        tail = float(rng.uniform(0.0, 1.0))
        b = input_coefficient(kap, K, q, h, hb, tail)
        ks = list(kap)
        while len(ks) < 400:
            ks.append(ks[-K] * q)
        hk = np.minimum(np.array(hb), h[:M])
        # sequences beyond M whose sum is at most the tail, placed anywhere
        for late in (np.zeros(50), np.r_[tail, np.zeros(49)], np.full(50, tail / 50),
                     np.r_[np.zeros(20), tail, np.zeros(29)]):
            seq = np.r_[hk, late]
            for m in range(1, seq.size + 1):
                s = sum(ks[m - k] * seq[k - 1] for k in range(1, m + 1))
                assert s <= b * (1 + 1e-12)


def test_partition_of_the_unstable_plant_into_components(unstable):
    ed = error_dynamics(unstable)
    coarse, fine = frame_partition(ed), frame_partition(ed, components=True)
    assert coarse.names == ("1", "2", "3")
    assert fine.applies
    assert fine.names == ("1", "2", "3", "3")
    assert [c.tolist() for c in fine.jumping] == [[6], [3, 4], [5], [7, 8]]
    # agent '1' reads x3 of '3' (hop 1), '3' reads (x1, x2) of '2' (hop 2): no longer summed
    # over the slowly contracting products of its hop 1
    assert [[fine.jumping[j].tolist() for j in r] for r in fine.reads] == \
        [[[5]], [], [], [[3, 4]]]
    assert sorted(np.concatenate([*fine.jumping, fine.flowing]).tolist()) == list(range(9))


# -- the certificate ----------------------------------------------------------------------

def _schedules(T, eps, p, seed):
    rng = np.random.default_rng(seed)
    ext = rng.choice([-1.0, 1.0], size=(p, 400))
    return [lambda i, k: T - eps, lambda i, k: T + eps,
            lambda i, k: T + eps * (1 if (k + i) % 2 else -1),
            lambda i, k: T + eps * (1 if i == 1 else -1),
            lambda i, k: T + eps * float(ext[i, k % 400])]


def _worst(obs, eps, rate, seed, periods=60):
    """The largest weighted transient of a few exact schedules (every initial error: the
    basis is propagated)."""
    T, p, n = obs.period, obs.scenario.p, obs.scenario.n
    e0 = np.eye(p * n).reshape(p * n, p, n)
    worst = 0.0
    for iv in _schedules(T, eps, p, seed):
        t, logs, _, _ = run_schedule(obs, e0, iv, None, periods * T)
        worst = max(worst, float(np.exp(logs + rate * t[None]).max()))
    return worst


@pytest.mark.slow  # ~10 s: the certificate and a refined search at jitter 0.12
def test_unstable_plant_within_ten_times_the_search(unstable):
    """The target of issue 20: kappa within 10x of the largest transient the search finds,
    at the requested rate (below every decay found); the search never beats it."""
    cert = certify(unstable, jitter=0.12)
    found = search(unstable, Imperfections(jitter=0.12), 0.5, refine=100)
    assert cert.details.source == "component frames"
    assert cert.rate == pytest.approx(0.5)
    assert found.kappa <= cert.kappa <= 10 * found.kappa
    assert 0.8 * found.decay <= cert.rate <= found.decay
    assert _worst(unstable, 0.12, cert.rate, 0) <= cert.kappa
    blocks = certify_robust(unstable, jitter=0.12, period_map=False)
    assert cert.kappa < blocks.kappa / 10
    assert cert.gamma_c <= blocks.gamma_c
    assert cert.gamma_d <= blocks.gamma_d


@pytest.mark.slow  # ~6 s: five jitter levels
def test_component_frames_shrink_with_the_jitter_to_the_nominal_kappa(unstable):
    ed = error_dynamics(unstable)
    nominal = certify(unstable)
    kappas = [frame_constants(ed, eps, nominal.rate, components=True).kappa
              for eps in (1e-6, 1e-3, 0.03, 0.06, 0.12)]
    assert kappas == sorted(kappas)
    assert nominal.kappa / 1.1 <= kappas[0] <= 1.1 * nominal.kappa


@pytest.mark.slow  # ~3 s: the certificate with the finer route failing
def test_a_failing_component_route_is_a_note(unstable, monkeypatch):
    import importlib

    rc = importlib.import_module("multihop.robust.certify")
    real = rc.frame_constants

    def fail_fine(ed, jitter, rate, components=False):
        if components:
            raise CertificateError("no contraction (test)")
        return real(ed, jitter, rate)
    monkeypatch.setattr(rc, "frame_constants", fail_fine)
    c = certify_robust(unstable, jitter=0.12)
    assert c.details.source != "component frames"
    assert any("component frames (robust.jittersplit) failed: no contraction (test)" in n
               for n in c.notes)


@st.composite
def _cases(draw):
    sigma = draw(st.sampled_from([-0.2, 0.1, 0.4]))
    omega = draw(st.sampled_from([0.8, 1.5, 2.5]))
    third = draw(st.sampled_from([-0.3, 0.2]))
    period = draw(st.sampled_from([0.2, 0.25]))
    frac = draw(st.sampled_from([1e-3, 0.1, 0.3, 0.45]))
    seed = draw(st.integers(0, 1000))
    return _unstable(sigma, omega, third, period, rate=0.5), frac * period, seed


@pytest.mark.slow  # ~1 min: component frames and exact searches on variants of the plant
@settings(max_examples=5, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(case=_cases())
def test_no_schedule_beats_the_component_frames(case):
    sc, eps, seed = case
    obs = designed_or_skip(sc)
    ed = error_dynamics(obs)
    fine = frame_partition(ed, components=True)
    assert fine.applies
    assert len(fine.jumping) > len(frame_partition(ed).jumping)
    rate = certify(obs).rate
    try:
        fc = frame_constants(ed, eps, rate, components=True)
    except CertificateError:
        return  # no contraction at this rate: the route refuses, nothing claimed
    assert _worst(obs, eps, rate, seed, periods=40) <= fc.kappa
    found = search(obs, Imperfections(jitter=eps), rate, periods=40, starts=2, seed=seed)
    assert found.kappa <= fc.kappa
    assert fc.gamma_c > 0
    assert fc.gamma_d > 0


def _ring(p=3):
    """A cycle of reads between agents, none between the agents' hops
    (:func:`helpers.oscillator_ring`)."""
    return oscillator_ring(p)


def test_components_of_a_ring_read_without_a_cycle():
    ed = error_dynamics(design(_ring(3)))
    assert not frame_partition(ed).applies
    fine = frame_partition(ed, components=True)
    assert fine.applies
    assert fine.names == ("1", "1", "2", "2", "3", "3")
    # each hop 2 reads the sender's hop 1, which reads only hop 0 (it never jumps)
    assert [[fine.names[j] for j in r] for r in fine.reads] == [[], ["3"], [], ["1"], [], ["2"]]
    assert all(not fine.reads[j] for r in fine.reads for j in r)


@pytest.mark.slow  # ~10 s: the certificate and a search on a 3-agent ring
def test_component_frames_certify_a_ring_the_event_frame_refuses():
    obs = design(_ring(3))
    cert = certify_robust(obs, jitter=0.01)
    assert cert.details.source == "component frames"
    assert any("event-frame route (robust.jitterframe) does not apply" in n for n in cert.notes)
    found = search(obs, Imperfections(jitter=0.01), cert.rate, periods=60, starts=2)
    assert found.kappa <= cert.kappa
    assert cert.rate <= found.decay
    blocks = certify_robust(obs, jitter=0.01, period_map=False)
    assert cert.kappa < blocks.kappa
