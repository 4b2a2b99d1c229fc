"""Statistical tests of the delay and loss models in :mod:`torchrl_delay.channel.models`.

Every expected distribution is computed independently of the model code (``scipy.stats`` or a few
lines of numpy written from the model's specification), never from the model's own ``pmf``. The
samples are compared with a chi-square goodness-of-fit test (bins with an expected count below 5 are
merged) and their support is checked exactly. All generators are seeded, so the tests are
deterministic; the p-value bound 1e-4 leaves a wide margin for a correct model while a wrong
distribution with 10^5 samples gives p-values many orders of magnitude smaller.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy import stats

from torchrl_delay.channel.models import (
    BernoulliLoss,
    BinomialDelay,
    EmpiricalDelay,
    FixedDelay,
    GilbertElliottLoss,
    HoldDelay,
    NoLoss,
    PoissonDelay,
    RDCUniformDelay,
    ScheduledDelay,
    TruncatedNormalDelay,
    UniformDelay,
)

CPU = torch.device("cpu")
SHAPE = (20000, 3, 2)  # 120000 i.i.d. streams
P_MIN = 1e-4


# ------------------------------------------------------------------------------------------ helpers
def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def draw_once(model, shape=SHAPE, max_delay=10, seed=0, step=None) -> torch.Tensor:
    """One batched sample from a fresh state."""
    state = model.init_state(shape, CPU)
    d, new_state = model.sample(state, step, _gen(seed), max_delay=max_delay)
    assert d.shape == torch.Size(shape)
    assert d.dtype == torch.long
    assert torch.equal(new_state, d)
    return d


def run_steps(model, shape, steps, max_delay=10, seed=0, step0=None) -> torch.Tensor:
    """``steps`` consecutive samples ``[T, *shape]``, advancing the episode step each time."""
    g = _gen(seed)
    state = model.init_state(shape, CPU)
    step = torch.zeros(shape[0], dtype=torch.long) if step0 is None else step0.clone()
    out = []
    for _ in range(steps):
        d, state = model.sample(state, step, g, max_delay=max_delay)
        out.append(d)
        step = step + 1
    return torch.stack(out)


def _merge_small_bins(obs: np.ndarray, exp: np.ndarray, min_expected: float = 5.0):
    """Merge adjacent bins (in value order) until each has an expected count >= ``min_expected``."""
    merged_obs, merged_exp = [], []
    acc_o = acc_e = 0.0
    for o, e in zip(obs, exp):
        acc_o += o
        acc_e += e
        if acc_e >= min_expected:
            merged_obs.append(acc_o)
            merged_exp.append(acc_e)
            acc_o = acc_e = 0.0
    if acc_e > 0 or acc_o > 0:
        if merged_obs:
            merged_obs[-1] += acc_o
            merged_exp[-1] += acc_e
        else:
            merged_obs.append(acc_o)
            merged_exp.append(acc_e)
    return np.asarray(merged_obs), np.asarray(merged_exp)


def assert_fits(samples: torch.Tensor, expected, p_min: float = P_MIN) -> float:
    """Exact support check plus a chi-square test of ``samples`` against ``expected[v] = P(value v)``.

    ``expected`` is indexed by value ``0..len-1`` (for delays the last entry is the overflow bin
    ``max_delay + 1``). Returns the p-value (1.0 when the distribution is degenerate).
    """
    x = samples.flatten().cpu().numpy().astype(np.int64)
    expected = np.asarray(expected, dtype=np.float64)
    assert abs(expected.sum() - 1.0) < 1e-9, f"bad reference distribution (sum {expected.sum()})"
    assert (expected >= 0).all()
    support = np.flatnonzero(expected > 0)
    outside = ~np.isin(x, support)
    assert not outside.any(), (
        f"values {np.unique(x[outside]).tolist()} outside the support {support.tolist()}"
    )
    n = x.size
    counts = np.bincount(x, minlength=expected.size)[support]
    exp = expected[support] * n
    # Every value with a large expected count must actually occur (this holds the support's ends).
    missing = support[(exp >= 30) & (counts == 0)]
    assert missing.size == 0, f"values {missing.tolist()} never drawn"
    obs, exp = _merge_small_bins(counts.astype(np.float64), exp)
    if obs.size < 2:
        return 1.0
    pvalue = float(stats.chisquare(obs, exp).pvalue)
    assert pvalue > p_min, (
        f"chi-square p={pvalue:.3g}; observed {counts.tolist()} vs expected {np.round(expected[support] * n, 1).tolist()}"
    )
    return pvalue


def fold(pmf_values: np.ndarray, max_delay: int, tail: float | None = None) -> np.ndarray:
    """A distribution over ``0..K`` folded into ``0..max_delay`` plus an overflow bin.

    ``tail`` overrides the overflow mass (e.g. a survival function for an unbounded support).
    """
    p = np.zeros(max_delay + 2)
    m = min(len(pmf_values), max_delay + 1)
    p[:m] = pmf_values[:m]
    p[-1] = pmf_values[max_delay + 1 :].sum() if tail is None else tail
    return p


def uniform_ref(low: int, high: int, max_delay: int) -> np.ndarray:
    k = np.arange(max(high, max_delay) + 1)
    return fold(stats.randint(low, high + 1).pmf(k), max_delay)


def poisson_ref(rate: float, shift: int, max_delay: int) -> np.ndarray:
    k = np.arange(max_delay + 1)
    dist = stats.poisson(rate, loc=shift)
    return fold(dist.pmf(k), max_delay, tail=dist.sf(max_delay))


def binom_ref(n: int, p: float, shift: int, max_delay: int) -> np.ndarray:
    k = np.arange(max(n + shift, max_delay) + 1)
    return fold(stats.binom(n, p, loc=shift).pmf(k), max_delay)


def truncnorm_ref(
    mean: float, std: float, low: int, high: int | None, max_delay: int
) -> np.ndarray:
    """P(k) ∝ Φ(k+½) − Φ(k−½) on [low, high] (an unbounded high overflows past max_delay)."""
    dist = stats.norm(mean, std)
    top = max_delay if high is None else max(high, max_delay)
    k = np.arange(top + 1)
    mass = np.where(k >= low, dist.cdf(k + 0.5) - dist.cdf(k - 0.5), 0.0)
    if high is None:
        total = dist.sf(low - 0.5)
        return fold(mass / total, max_delay, tail=dist.sf(max_delay + 0.5) / total)
    mass = np.where(k <= high, mass, 0.0)
    return fold(mass / (dist.cdf(high + 0.5) - dist.cdf(low - 0.5)), max_delay)


def point_ref(value: int, max_delay: int) -> np.ndarray:
    p = np.zeros(max_delay + 2)
    p[min(value, max_delay + 1)] = 1.0
    return p


# ----------------------------------------------------------------------------- 1. goodness of fit
IID_CASES = [
    # (id, model factory, max_delay, reference distribution)
    ("fixed", lambda: FixedDelay(3), 10, point_ref(3, 10)),
    ("fixed-zero", lambda: FixedDelay(0), 4, point_ref(0, 4)),
    ("fixed-overflow", lambda: FixedDelay(7), 5, point_ref(7, 5)),
    ("uniform", lambda: UniformDelay(2, 7), 10, uniform_ref(2, 7, 10)),
    ("uniform-degenerate", lambda: UniformDelay(4, 4), 6, point_ref(4, 6)),
    ("uniform-overflow", lambda: UniformDelay(2, 12), 8, uniform_ref(2, 12, 8)),
    ("poisson", lambda: PoissonDelay(2.5), 12, poisson_ref(2.5, 0, 12)),
    ("poisson-shift-tail", lambda: PoissonDelay(2.5, shift=1), 5, poisson_ref(2.5, 1, 5)),
    ("poisson-large", lambda: PoissonDelay(6.0, shift=2), 10, poisson_ref(6.0, 2, 10)),
    ("binomial", lambda: BinomialDelay(8, 0.3, shift=2), 12, binom_ref(8, 0.3, 2, 12)),
    ("binomial-overflow", lambda: BinomialDelay(10, 0.6), 6, binom_ref(10, 0.6, 0, 6)),
    ("binomial-p1", lambda: BinomialDelay(5, 1.0, shift=1), 8, point_ref(6, 8)),
    ("binomial-p0", lambda: BinomialDelay(5, 0.0, shift=1), 8, point_ref(1, 8)),
    (
        "truncnorm",
        lambda: TruncatedNormalDelay(4.0, 1.5, 1, 7),
        10,
        truncnorm_ref(4.0, 1.5, 1, 7, 10),
    ),
    (
        "truncnorm-offcentre",
        lambda: TruncatedNormalDelay(0.3, 2.0, 0, 5),
        8,
        truncnorm_ref(0.3, 2.0, 0, 5, 8),
    ),
    (
        "truncnorm-unbounded",
        lambda: TruncatedNormalDelay(4.0, 1.5, 1, None),
        6,
        truncnorm_ref(4.0, 1.5, 1, None, 6),
    ),
    (
        "truncnorm-high-past-max",
        lambda: TruncatedNormalDelay(5.0, 2.0, 2, 12),
        7,
        truncnorm_ref(5.0, 2.0, 2, 12, 7),
    ),
    (
        "empirical",
        lambda: EmpiricalDelay([1, 0, 3, 2, 4]),
        6,
        fold(np.array([1, 0, 3, 2, 4]) / 10.0, 6),
    ),
    (
        "empirical-truncated",
        lambda: EmpiricalDelay([1, 0, 3, 2, 4]),
        2,
        fold(np.array([1, 0, 3, 2, 4]) / 10.0, 2),
    ),
    (
        "empirical-probabilities",
        lambda: EmpiricalDelay(torch.tensor([0.0, 0.0, 0.25, 0.75])),
        5,
        fold(np.array([0.0, 0.0, 0.25, 0.75]), 5),
    ),
]


@pytest.mark.parametrize(
    ("factory", "max_delay", "reference"),
    [case[1:] for case in IID_CASES],
    ids=[case[0] for case in IID_CASES],
)
def test_iid_delay_goodness_of_fit(factory, max_delay, reference):
    model = factory()
    d = draw_once(model, max_delay=max_delay, seed=1)
    assert_fits(d, reference)
    # The model's own pmf (which drives its sampler) is finite and equals the scipy reference.
    pmf = model.pmf(max_delay)
    assert pmf.shape == (max_delay + 2,) and bool(torch.isfinite(pmf).all())
    np.testing.assert_allclose(pmf.numpy(), reference, atol=1e-9)


def test_iid_delay_fresh_every_step():
    """A stationary model keeps its distribution and draws independently at later steps."""
    model = PoissonDelay(2.0, shift=1)
    d = run_steps(model, (4000, 3, 2), steps=5, max_delay=8, seed=3)
    assert_fits(d[-1], poisson_ref(2.0, 1, 8))
    assert_fits(d, poisson_ref(2.0, 1, 8))
    # Independent draws: P(d_t == d_{t-1}) = sum_k p_k^2.
    ref = poisson_ref(2.0, 1, 8)
    repeat = (d[1:] == d[:-1]).double().mean().item()
    assert abs(repeat - (ref**2).sum()) < 0.01


def test_goodness_of_fit_has_power():
    """The checker is not vacuous: a slightly wrong reference is rejected."""
    d = draw_once(PoissonDelay(2.5), max_delay=12, seed=1)
    with pytest.raises(AssertionError, match="chi-square"):
        assert_fits(d, poisson_ref(2.6, 0, 12))
    d = draw_once(UniformDelay(0, 4), max_delay=6, seed=1)
    with pytest.raises(AssertionError, match="never drawn"):
        assert_fits(d, uniform_ref(0, 5, 6))
    with pytest.raises(AssertionError, match="chi-square"):
        assert_fits(d, [0.19, 0.2, 0.2, 0.2, 0.21, 0.0, 0.0, 0.0])  # 1% off at both ends
    with pytest.raises(AssertionError, match="outside the support"):
        assert_fits(d, uniform_ref(1, 4, 6))
    d = draw_once(TruncatedNormalDelay(4.0, 1.5, 1, 7), max_delay=10, seed=1)
    with pytest.raises(AssertionError, match="chi-square"):
        # The continuous (non-discretised) density at the integers is a different distribution.
        k = np.arange(1, 8)
        dens = stats.norm(4.0, 1.5).pdf(k)
        wrong = np.zeros(12)
        wrong[1:8] = dens / dens.sum()
        assert_fits(d, wrong)


# -------------------------------------------------------------------------- 2. per-stream params
def test_uniform_per_stream_rows():
    low, high = torch.tensor([[0], [5]]), torch.tensor([[2], [9]])
    d = draw_once(UniformDelay(low, high), shape=(20000, 2, 3), max_delay=10, seed=2)
    assert_fits(d[:, 0], uniform_ref(0, 2, 10))
    assert_fits(d[:, 1], uniform_ref(5, 9, 10))
    # Each block of a row on its own too.
    for k in range(3):
        assert_fits(d[:, 1, k], uniform_ref(5, 9, 10))


def test_fixed_per_stream_tensor():
    delays = torch.tensor([[1, 2, 3], [4, 5, 9]])
    d = draw_once(FixedDelay(delays), shape=(64, 2, 3), max_delay=6, seed=0)
    expected = torch.where(delays > 6, 7, delays)  # 9 > max_delay overflows
    assert torch.equal(d, expected.expand(64, 2, 3))


def test_poisson_binomial_per_stream():
    d = draw_once(PoissonDelay(torch.tensor([[1.0], [4.0]])), shape=(20000, 2, 3), max_delay=9)
    assert_fits(d[:, 0], poisson_ref(1.0, 0, 9))
    assert_fits(d[:, 1], poisson_ref(4.0, 0, 9))
    model = BinomialDelay(n=torch.tensor([4, 10, 6]), p=torch.tensor([0.5, 0.2, 0.9]), shift=1)
    d = draw_once(model, shape=(20000, 2, 3), max_delay=12, seed=5)
    for k, (n, p) in enumerate([(4, 0.5), (10, 0.2), (6, 0.9)]):
        assert_fits(d[:, :, k], binom_ref(n, p, 1, 12))


def test_truncnorm_and_empirical_per_stream():
    model = TruncatedNormalDelay(torch.tensor([[1.0], [6.0]]), torch.tensor([[1.0], [2.0]]), 0, 9)
    d = draw_once(model, shape=(20000, 2, 3), max_delay=9, seed=6)
    assert_fits(d[:, 0], truncnorm_ref(1.0, 1.0, 0, 9, 9))
    assert_fits(d[:, 1], truncnorm_ref(6.0, 2.0, 0, 9, 9))
    weights = torch.tensor([[[1.0, 1.0, 0.0, 0.0]], [[0.0, 0.0, 1.0, 3.0]]])  # [A=2, K=1, 4]
    d = draw_once(EmpiricalDelay(weights), shape=(20000, 2, 3), max_delay=5, seed=7)
    assert_fits(d[:, 0], fold(np.array([0.5, 0.5, 0.0, 0.0]), 5))
    assert_fits(d[:, 1], fold(np.array([0.0, 0.0, 0.25, 0.75]), 5))


# ------------------------------------------------------------------------------------ 3. RDC uniform
def _rdc_distribution(low: int, high: int, steps: int) -> np.ndarray:
    """Exact law of RDC's age after ``steps`` transitions, from its specification.

    Step 0 draws ``U[low, high]``; afterwards ``d_t = min(fresh, d_{t-1} + 1)`` with a fresh uniform.
    """
    m = high - low + 1
    trans = np.zeros((m, m))  # over values low..high
    for j in range(m):
        trans[j, : j + 1] = 1.0 / m  # fresh <= previous: keep the fresh one
        if j + 1 < m:
            trans[j, j + 1] = (m - 1 - j) / m  # fresh > previous: clamped to previous + 1
    law = np.full(m, 1.0 / m)
    for _ in range(steps):
        law = law @ trans
    return law


def test_rdc_uniform_age_grows_by_at_most_one():
    low, high, steps = 2, 8, 60
    d = run_steps(RDCUniformDelay(low, high), (1000, 3, 2), steps, max_delay=10, seed=4)
    assert int(d.min()) == low and int(d.max()) == high  # within and reaching both ends
    inc = d[1:] - d[:-1]
    assert int(inc.max()) == 1, "the age grew by more than one step"
    assert (inc == 1).any() and (inc < -1).any()  # clamped growth and fresh drops both occur
    t = torch.arange(steps).view(-1, 1, 1, 1)
    stamp = t - d
    assert bool((stamp[1:] >= stamp[:-1]).all()), "the shown stamp went backwards"
    # Every stream individually visits several ages.
    assert bool(((d.amax(0) - d.amin(0)) >= 3).all())
    # The first sample is a plain uniform draw; later ones follow the clamped chain's exact law.
    ref0 = np.zeros(12)
    ref0[low : high + 1] = _rdc_distribution(low, high, 0)
    assert_fits(d[0], ref0)
    for s in (1, 5, steps - 1):
        ref = np.zeros(12)
        ref[low : high + 1] = _rdc_distribution(low, high, s)
        assert_fits(d[s], ref)


def test_rdc_uniform_per_stream_and_receiver_side():
    low, high = torch.tensor([[0], [4]]), torch.tensor([[3], [9]])
    model = RDCUniformDelay(low, high)
    assert model.receiver_side and not UniformDelay(0, 3).receiver_side
    d = run_steps(model, (500, 2, 3), 30, max_delay=10, seed=5)
    assert int(d[:, :, 0].min()) == 0 and int(d[:, :, 0].max()) == 3
    assert int(d[:, :, 1].min()) == 4 and int(d[:, :, 1].max()) == 9
    assert int((d[1:] - d[:-1]).max()) == 1


# ----------------------------------------------------------------------------------------- 4. hold
def _repeat_fraction(d: torch.Tensor) -> tuple[int, int]:
    same = d[1:] == d[:-1]
    return int(same.sum()), same.numel()


def test_hold_delay_repeat_rate_uniform_base():
    p = 0.6
    d = run_steps(HoldDelay(UniformDelay(0, 4), p), (2000, 3, 2), 40, max_delay=6, seed=8)
    # With a uniform base each step repeats independently with probability p + (1 - p) / 5.
    k, n = _repeat_fraction(d)
    expected = p + (1 - p) * 0.2
    assert stats.binomtest(k, n, expected).pvalue > P_MIN, (k / n, expected)
    ref = uniform_ref(0, 4, 6)
    assert_fits(d[0], ref)
    assert_fits(d[-1], ref)
    assert_fits(d[17], ref)


def test_hold_delay_repeat_rate_binomial_base():
    p = 0.3
    base = BinomialDelay(6, 0.4)
    d = run_steps(HoldDelay(base, p), (2000, 3, 2), 40, max_delay=8, seed=9)
    ref = binom_ref(6, 0.4, 0, 8)
    k, n = _repeat_fraction(d)
    expected = p + (1 - p) * (ref**2).sum()
    assert abs(k / n - expected) < 0.006, (k / n, expected)
    assert_fits(d[-1], ref)
    assert_fits(d[20], ref)


def test_hold_delay_extremes_and_per_stream_p():
    d = run_steps(HoldDelay(UniformDelay(0, 9), 1.0), (500, 3, 2), 20, max_delay=10, seed=10)
    assert bool((d == d[0]).all()), "p=1 must hold the first delay forever"
    assert_fits(d[0], uniform_ref(0, 9, 10))
    d = run_steps(HoldDelay(UniformDelay(0, 4), 0.0), (2000, 3, 2), 20, max_delay=6, seed=11)
    k, n = _repeat_fraction(d)
    assert stats.binomtest(k, n, 0.2).pvalue > P_MIN
    # Per-stream p: receiver 0 never holds, receiver 1 holds with 0.9.
    model = HoldDelay(UniformDelay(0, 4), torch.tensor([[0.0], [0.9]]))
    d = run_steps(model, (2000, 2, 3), 20, max_delay=6, seed=12)
    k0, n0 = _repeat_fraction(d[:, :, 0])
    k1, n1 = _repeat_fraction(d[:, :, 1])
    assert stats.binomtest(k0, n0, 0.2).pvalue > P_MIN
    assert stats.binomtest(k1, n1, 0.9 + 0.1 * 0.2).pvalue > P_MIN
    assert_fits(d[-1, :, 1], uniform_ref(0, 4, 6))


def test_hold_delay_keeps_base_side():
    assert HoldDelay(RDCUniformDelay(0, 4), 0.5).receiver_side
    assert not HoldDelay(UniformDelay(0, 4), 0.5).receiver_side
    # Holding an RDC age still never grows it by more than one.
    d = run_steps(HoldDelay(RDCUniformDelay(1, 6), 0.5), (500, 3, 2), 40, max_delay=8, seed=13)
    assert int((d[1:] - d[:-1]).max()) == 1
    assert int(d.min()) == 1 and int(d.max()) == 6


# ------------------------------------------------------------------------------------ 5. scheduled
def _schedule():
    return ScheduledDelay(
        [
            (10, PoissonDelay(3.0)),
            (0, UniformDelay(0, 2)),
            (5, FixedDelay(7)),
        ]  # unsorted on purpose
    )


def test_scheduled_delay_envs_use_their_segment():
    b = 15000
    step = torch.arange(b) % 15  # steps 0..14: 5 envs of every step per 15
    d = draw_once(_schedule(), shape=(b, 3, 2), max_delay=12, seed=14, step=step)
    seg0, seg1, seg2 = step < 5, (step >= 5) & (step < 10), step >= 10
    assert_fits(d[seg0], uniform_ref(0, 2, 12))
    assert bool((d[seg1] == 7).all())
    assert_fits(d[seg2], poisson_ref(3.0, 0, 12))
    # Boundaries: step 4 is still segment 0, step 5 already segment 1, step 10 segment 2.
    assert int(d[step == 4].max()) <= 2
    assert bool((d[step == 5] == 7).all())
    assert_fits(d[step == 10], poisson_ref(3.0, 0, 12))


def test_scheduled_delay_over_an_episode():
    # All envs start at step 0; envs 1000.. start mid-episode at step 8.
    b = 2000
    step0 = torch.where(torch.arange(b) < 1000, 0, 8)
    d = run_steps(_schedule(), (b, 3, 2), 12, max_delay=12, seed=15, step0=step0)
    first, late = slice(0, 1000), slice(1000, None)
    assert int(d[:5, first].max()) <= 2  # steps 0..4
    assert bool((d[5:10, first] == 7).all())  # steps 5..9
    assert bool((d[:2, late] == 7).all())  # steps 8, 9
    assert_fits(d[2:, late], poisson_ref(3.0, 0, 12))  # steps 10..19
    assert_fits(d[10:, first], poisson_ref(3.0, 0, 12))


def test_scheduled_delay_per_stream_segment_and_pmf():
    per_stream = UniformDelay(torch.tensor([[0], [5]]), torch.tensor([[2], [9]]))
    sched = ScheduledDelay([(0, per_stream), (3, FixedDelay(1))])
    b = 20000
    step = torch.arange(b) % 2 * 3  # 0 or 3
    d = draw_once(sched, shape=(b, 2, 3), max_delay=10, seed=16, step=step)
    early = step == 0
    assert_fits(d[early][:, 0], uniform_ref(0, 2, 10))
    assert_fits(d[early][:, 1], uniform_ref(5, 9, 10))
    assert bool((d[~early] == 1).all())
    sched = ScheduledDelay([(0, FixedDelay(2)), (10, FixedDelay(6))])
    # Without a step (no episode clock) the first segment applies.
    assert torch.equal(draw_once(sched, shape=(4, 3, 2), max_delay=8), torch.full((4, 3, 2), 2))
    assert sched.pmf(8).argmax(-1).item() == 2
    assert sched.pmf(6, torch.tensor([3, 9, 10, 12])).argmax(-1).flatten().tolist() == [2, 2, 6, 6]


def test_hold_of_schedule():
    model = HoldDelay(ScheduledDelay([(0, FixedDelay(2)), (5, UniformDelay(4, 6))]), 0.5)
    d = run_steps(model, (1000, 3, 2), 12, max_delay=8, seed=17)
    assert bool((d[:5] == 2).all())
    later = d[5:]
    # Holding may keep the 2 of the first segment; fresh draws come from the second.
    assert set(torch.unique(later).tolist()) <= {2, 4, 5, 6}
    assert (later[-1] != 2).float().mean() > 0.95


# --------------------------------------------------------------------------------------- 6. losses
def _run_loss(model, shape, steps, seed=0) -> torch.Tensor:
    g = _gen(seed)
    state = model.init_state(shape, CPU)
    out = []
    for _ in range(steps):
        lost, state = model.sample(state, None, g)
        assert lost.dtype == torch.bool and lost.shape == torch.Size(shape)
        out.append(lost)
    return torch.stack(out)


def _lag1_autocorr(x: torch.Tensor) -> float:
    """Pooled lag-1 autocorrelation over time (dim 0) of a 0/1 sequence per stream."""
    x = x.double().flatten(1)
    a, b = x[:-1].flatten(), x[1:].flatten()
    return float(np.corrcoef(a.numpy(), b.numpy())[0, 1])


def _burst_lengths(lost: torch.Tensor) -> np.ndarray:
    """Lengths of runs of consecutive losses that start and end strictly inside the window."""
    x = lost.flatten(1).T.numpy().astype(np.int8)  # [S, T]
    s, t = x.shape
    padded = np.zeros((s, t + 2), dtype=np.int8)
    padded[:, 1:-1] = x
    diff = np.diff(padded, axis=1)  # +1 at a run start (index = start), -1 after its end
    starts = np.argwhere(diff == 1)
    ends = np.argwhere(diff == -1)
    assert np.array_equal(starts[:, 0], ends[:, 0])
    lengths = ends[:, 1] - starts[:, 1]
    inside = (starts[:, 1] > 0) & (ends[:, 1] < t)
    return lengths[inside]


def test_no_loss():
    lost = _run_loss(NoLoss(), (100, 3, 2), 5)
    assert not lost.any() and NoLoss().loss_rate() == 0.0


def test_bernoulli_loss_rate_and_independence():
    p = 0.2
    lost = _run_loss(BernoulliLoss(p), (2000, 3, 2), 20, seed=18)
    assert stats.binomtest(int(lost.sum()), lost.numel(), p).pvalue > P_MIN
    assert stats.binomtest(int(lost[0].sum()), lost[0].numel(), p).pvalue > P_MIN
    assert abs(_lag1_autocorr(lost)) < 0.02
    assert BernoulliLoss(p).loss_rate() == pytest.approx(p)
    assert not _run_loss(BernoulliLoss(0.0), (100, 3, 2), 5).any()
    assert _run_loss(BernoulliLoss(1.0), (100, 3, 2), 5).all()


def test_bernoulli_loss_per_stream():
    model = BernoulliLoss(torch.tensor([[0.0], [0.5]]))
    lost = _run_loss(model, (5000, 2, 3), 4, seed=19)
    assert not lost[:, :, 0].any()
    row = lost[:, :, 1]
    assert stats.binomtest(int(row.sum()), row.numel(), 0.5).pvalue > P_MIN
    assert model.loss_rate() == pytest.approx(0.25)


def test_gilbert_elliott_bursts():
    p_gb, p_bg = 0.05, 0.25
    model = GilbertElliottLoss(p_gb, p_bg)
    rate = p_gb / (p_gb + p_bg)
    assert model.loss_rate() == pytest.approx(rate)
    lost = _run_loss(model, (500, 2, 2), 400, seed=20)
    # The chain starts stationary: the rate is right at the first and at the last step
    # (independent across streams, so an exact binomial test applies).
    assert stats.binomtest(int(lost[0].sum()), lost[0].numel(), rate).pvalue > P_MIN
    assert stats.binomtest(int(lost[-1].sum()), lost[-1].numel(), rate).pvalue > P_MIN
    # Overall rate (correlated in time: the standard error is about 1e-3).
    assert abs(lost.double().mean().item() - rate) < 0.006
    # Transition probabilities P(lost | lost before) = 1 - p_bg and P(lost | kept before) = p_gb.
    prev, nxt = lost[:-1], lost[1:]
    stay = int((prev & nxt).sum()) / int(prev.sum())
    enter = int((~prev & nxt).sum()) / int((~prev).sum())
    assert abs(stay - (1 - p_bg)) < 0.01 and abs(enter - p_gb) < 0.003, (stay, enter)
    # Mean burst length 1 / p_bg, and the bursts are geometric.
    bursts = _burst_lengths(lost)
    assert bursts.size > 20000
    assert abs(bursts.mean() - 1 / p_bg) < 0.15, bursts.mean()
    kmax = 30
    geom = stats.geom(p_bg).pmf(np.arange(kmax + 1))
    geom[-1] += stats.geom(p_bg).sf(kmax)
    assert_fits(torch.from_numpy(np.minimum(bursts, kmax)), geom)
    # Bursty: lag-1 autocorrelation 1 - p_gb - p_bg = 0.7, far from Bernoulli's 0.
    rho = _lag1_autocorr(lost)
    assert rho > 0.5 and abs(rho - (1 - p_gb - p_bg)) < 0.03, rho


def test_gilbert_elliott_partial_losses():
    model = GilbertElliottLoss(0.1, 0.3, loss_good=0.05, loss_bad=0.6)
    pb = 0.1 / 0.4
    assert model.loss_rate() == pytest.approx(pb * 0.6 + (1 - pb) * 0.05)
    lost = _run_loss(model, (500, 2, 2), 200, seed=21)
    assert stats.binomtest(int(lost[0].sum()), lost[0].numel(), model.loss_rate()).pvalue > P_MIN
    assert abs(lost.double().mean().item() - model.loss_rate()) < 0.006


def test_gilbert_elliott_from_rate():
    model = GilbertElliottLoss.from_rate(0.3, 4)
    assert model.loss_rate() == pytest.approx(0.3)
    assert model.p_bg == pytest.approx(0.25)
    assert model.p_gb == pytest.approx(0.3 * 0.25 / 0.7)
    lost = _run_loss(model, (500, 2, 2), 400, seed=22)
    assert abs(lost.double().mean().item() - 0.3) < 0.01
    bursts = _burst_lengths(lost)
    assert abs(bursts.mean() - 4.0) < 0.15, bursts.mean()
    assert _lag1_autocorr(lost) > 0.5
    # A Bernoulli loss of the same rate is not bursty: mean run length 1 / (1 - 0.3).
    iid = _run_loss(BernoulliLoss(0.3), (500, 2, 2), 400, seed=23)
    assert abs(_burst_lengths(iid).mean() - 1 / 0.7) < 0.05
    assert abs(_lag1_autocorr(iid)) < 0.02


def test_gilbert_elliott_reset_restarts_stationary():
    model = GilbertElliottLoss(0.02, 0.1)
    state = model.init_state((20000, 3), CPU)
    lost, state = model.sample(state, None, _gen(24))
    assert state.dtype == torch.uint8 and set(torch.unique(state).tolist()) <= {0, 1}
    assert stats.binomtest(int(lost.sum()), lost.numel(), model.loss_rate()).pvalue > P_MIN


# ------------------------------------------------------------------------------ 7. reproducibility
RANDOM_MODELS = {
    "uniform": lambda: UniformDelay(0, 6),
    "poisson": lambda: PoissonDelay(2.0, 1),
    "binomial": lambda: BinomialDelay(6, 0.5),
    "truncnorm": lambda: TruncatedNormalDelay(3.0, 1.0, 0, 6),
    "empirical": lambda: EmpiricalDelay([1, 2, 3, 4]),
    "rdc": lambda: RDCUniformDelay(0, 6),
    "hold": lambda: HoldDelay(PoissonDelay(2.0), 0.5),
    "scheduled": lambda: ScheduledDelay([(0, UniformDelay(0, 3)), (2, PoissonDelay(3.0))]),
    "bernoulli": lambda: BernoulliLoss(0.3),
    "gilbert": lambda: GilbertElliottLoss.from_rate(0.3, 3.0),
}


def _trajectory(model, seed: int) -> torch.Tensor:
    if isinstance(model, (BernoulliLoss, GilbertElliottLoss)):
        return _run_loss(model, (50, 3, 2), 6, seed=seed)
    return run_steps(model, (50, 3, 2), 6, max_delay=8, seed=seed)


@pytest.mark.parametrize("name", list(RANDOM_MODELS))
def test_reproducible_with_seed(name):
    a = _trajectory(RANDOM_MODELS[name](), seed=123)
    b = _trajectory(RANDOM_MODELS[name](), seed=123)
    c = _trajectory(RANDOM_MODELS[name](), seed=124)
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


def test_reproducible_reusing_a_model_instance():
    """The cached CDF does not change a model's draws, whatever max_delay came first."""
    model = PoissonDelay(2.0)
    small = run_steps(model, (50, 3, 2), 3, max_delay=4, seed=5)
    large = run_steps(model, (50, 3, 2), 3, max_delay=8, seed=5)
    assert torch.equal(large, run_steps(PoissonDelay(2.0), (50, 3, 2), 3, max_delay=8, seed=5))
    assert int(large.max()) > 5  # the larger buffer really holds larger delays
    assert torch.equal(small, large.clamp_max(5))  # same uniforms, overflow at 5
    assert torch.equal(small, run_steps(model, (50, 3, 2), 3, max_delay=4, seed=5))


# ------------------------------------------------------------------------------ 8. bad parameters
BAD_PARAMS = [
    ("fixed-negative", lambda: FixedDelay(-1), "FixedDelay: delay must be >= 0 steps"),
    (
        "fixed-negative-tensor",
        lambda: FixedDelay(torch.tensor([1, -2])),
        "FixedDelay: delay must be >= 0",
    ),
    ("uniform-negative-low", lambda: UniformDelay(-1, 3), "UniformDelay: low must be >= 0"),
    ("uniform-low-above-high", lambda: UniformDelay(5, 2), "UniformDelay needs low <= high"),
    (
        "uniform-per-stream-low-above-high",
        lambda: UniformDelay(torch.tensor([0, 4]), torch.tensor([3, 3])),
        "UniformDelay needs",
    ),
    ("rdc-low-above-high", lambda: RDCUniformDelay(4, 1), "UniformDelay needs"),
    ("poisson-zero-rate", lambda: PoissonDelay(0.0), "PoissonDelay needs rate > 0"),
    ("poisson-negative-rate", lambda: PoissonDelay(-1.0), "PoissonDelay needs rate > 0"),
    ("poisson-negative-shift", lambda: PoissonDelay(1.0, shift=-1), "shift must be >= 0"),
    ("binomial-negative-n", lambda: BinomialDelay(-1, 0.5), "BinomialDelay: n must be >= 0"),
    (
        "binomial-p-above-1",
        lambda: BinomialDelay(4, 1.5),
        r"BinomialDelay: p must be a probability in \[0, 1\]",
    ),
    (
        "binomial-p-below-0",
        lambda: BinomialDelay(4, -0.1),
        r"BinomialDelay: p must be a probability in \[0, 1\]",
    ),
    ("binomial-negative-shift", lambda: BinomialDelay(4, 0.5, shift=-2), "shift must be >= 0"),
    ("truncnorm-zero-std", lambda: TruncatedNormalDelay(3.0, 0.0), "std > 0"),
    ("truncnorm-negative-std", lambda: TruncatedNormalDelay(3.0, -1.0), "std > 0"),
    (
        "truncnorm-negative-low",
        lambda: TruncatedNormalDelay(3.0, 1.0, low=-1),
        "(low must be >= 0|low <= high)",
    ),
    (
        "truncnorm-high-below-low",
        lambda: TruncatedNormalDelay(3.0, 1.0, low=4, high=2),
        "(low must be >= 0|low <= high)",
    ),
    ("empirical-negative", lambda: EmpiricalDelay([1.0, -1.0, 2.0]), "non-negative weights"),
    ("empirical-zero-sum", lambda: EmpiricalDelay([0.0, 0.0]), "positive sum"),
    ("empirical-scalar", lambda: EmpiricalDelay(3.0), "EmpiricalDelay needs"),
    (
        "hold-p-above-1",
        lambda: HoldDelay(FixedDelay(1), 1.5),
        r"HoldDelay: p must be a probability in \[0, 1\]",
    ),
    (
        "hold-p-below-0",
        lambda: HoldDelay(FixedDelay(1), -0.1),
        r"HoldDelay: p must be a probability in \[0, 1\]",
    ),
    ("scheduled-late-start", lambda: ScheduledDelay([(1, FixedDelay(2))]), "starting at step 0"),
    ("scheduled-empty", lambda: ScheduledDelay([]), "starting at step 0"),
    (
        "scheduled-mixed-sides",
        lambda: ScheduledDelay([(0, FixedDelay(1)), (5, RDCUniformDelay(0, 3))]),
        "receiver-side",
    ),
    (
        # RDC's age clamp and HoldDelay's memory would be lost in a schedule (sampled i.i.d.).
        "scheduled-stateful-rdc",
        lambda: ScheduledDelay([(0, RDCUniformDelay(0, 2)), (5, RDCUniformDelay(2, 6))]),
        "must be i.i.d. models",
    ),
    (
        "scheduled-stateful-hold",
        lambda: ScheduledDelay([(0, HoldDelay(UniformDelay(0, 3), 0.5))]),
        "must be i.i.d. models",
    ),
    (
        "bernoulli-above-1",
        lambda: BernoulliLoss(1.2),
        r"BernoulliLoss: p must be a probability in \[0, 1\]",
    ),
    (
        "bernoulli-below-0",
        lambda: BernoulliLoss(-0.2),
        r"BernoulliLoss: p must be a probability in \[0, 1\]",
    ),
    ("ge-p-gb", lambda: GilbertElliottLoss(1.5, 0.2), "p_good_to_bad must be a probability"),
    ("ge-p-bg", lambda: GilbertElliottLoss(0.1, -0.2), "p_bad_to_good must be a probability"),
    (
        "ge-loss-bad",
        lambda: GilbertElliottLoss(0.1, 0.2, loss_bad=1.1),
        "loss_bad must be a probability",
    ),
    (
        "ge-loss-good",
        lambda: GilbertElliottLoss(0.1, 0.2, loss_good=-0.1),
        "loss_good must be a probability",
    ),
    ("ge-frozen", lambda: GilbertElliottLoss(0.0, 0.0), "never moves"),
    ("ge-rate-zero", lambda: GilbertElliottLoss.from_rate(0.0, 4), "from_rate needs"),
    ("ge-rate-one", lambda: GilbertElliottLoss.from_rate(1.0, 4), "from_rate needs"),
    ("ge-short-burst", lambda: GilbertElliottLoss.from_rate(0.3, 0.5), "mean_burst >= 1"),
    ("ge-infeasible", lambda: GilbertElliottLoss.from_rate(0.9, 1.0), "p_good_to_bad > 1"),
    # NaN / inf never pass, whole numbers where a step count is meant
    ("fixed-nan", lambda: FixedDelay(float("nan")), "FixedDelay: delay must be finite"),
    ("fixed-non-integer", lambda: FixedDelay(2.7), "must be a whole number"),
    ("uniform-non-integer", lambda: UniformDelay(1, 3.5), "must be a whole number"),
    ("uniform-inf", lambda: UniformDelay(0, float("inf")), "high must be finite"),
    ("poisson-nan", lambda: PoissonDelay(float("nan")), "PoissonDelay: rate must be finite"),
    ("poisson-inf", lambda: PoissonDelay(float("inf")), "rate must be finite"),
    ("binomial-nan-p", lambda: BinomialDelay(4, float("nan")), "p must be finite"),
    ("binomial-non-integer-n", lambda: BinomialDelay(2.5, 0.5), "must be a whole number"),
    ("truncnorm-nan-mean", lambda: TruncatedNormalDelay(float("nan"), 1.0), "mean must be finite"),
    ("truncnorm-nan-std", lambda: TruncatedNormalDelay(3.0, float("nan")), "std must be finite"),
    ("truncnorm-non-integer-low", lambda: TruncatedNormalDelay(3.0, 1.0, low=0.5), "whole number"),
    (
        "truncnorm-empty-window",
        lambda: TruncatedNormalDelay(100.0, 0.1, low=0, high=3),
        "no mass in",
    ),
    ("empirical-nan", lambda: EmpiricalDelay([1.0, float("nan")]), "weights must be finite"),
    ("hold-nan", lambda: HoldDelay(FixedDelay(1), float("nan")), "p must be finite"),
    ("scheduled-non-integer", lambda: ScheduledDelay([(0.5, FixedDelay(1))]), "whole number"),
    (
        "scheduled-duplicate-start",
        lambda: ScheduledDelay([(0, FixedDelay(1)), (0, FixedDelay(2))]),
        "same step",
    ),
    ("bernoulli-nan", lambda: BernoulliLoss(float("nan")), "BernoulliLoss: p must be finite"),
    ("ge-nan", lambda: GilbertElliottLoss(float("nan"), 0.2), "p_good_to_bad must be finite"),
    (
        "ge-rate-nan",
        lambda: GilbertElliottLoss.from_rate(float("nan"), 4),
        "loss_rate must be finite",
    ),
    ("ge-burst-nan", lambda: GilbertElliottLoss.from_rate(0.3, float("nan")), "mean_burst must be"),
]


@pytest.mark.parametrize(
    ("factory", "message"),
    [case[1:] for case in BAD_PARAMS],
    ids=[case[0] for case in BAD_PARAMS],
)
def test_bad_parameters_raise(factory, message):
    with pytest.raises(ValueError, match=message):
        factory()


def test_boundary_parameters_are_accepted():
    FixedDelay(0)
    UniformDelay(0, 0)
    BinomialDelay(0, 0.0)
    BinomialDelay(3, 1.0)
    HoldDelay(FixedDelay(1), 0.0)
    HoldDelay(FixedDelay(1), 1.0)
    BernoulliLoss(0.0)
    BernoulliLoss(1.0)
    GilbertElliottLoss(1.0, 1.0, loss_good=0.0, loss_bad=1.0)
    GilbertElliottLoss.from_rate(0.5, 1.0)  # p_good_to_bad exactly 1
