"""The encoder's measurement model without FMI: counts, noise, bias, delay, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from flexlink.fmus.encoder.core import EncoderCore, resolution
from flexlink.fmus.encoder.noise import standard_normal, stream_key
from scipy import stats

N_SAMPLES = 100_000
#: Bounds of 4.5 standard errors: a correct generator fails one with probability ~7e-6
#: (and the seeds are fixed, so a pass is a pass on every machine).
Z = 4.5


def _noise(seed: int, n: int = N_SAMPLES, std: float = 1.0) -> np.ndarray:
    core = EncoderCore(counts_per_revolution=0, noise_std=std, seed=seed)
    out = np.empty(n)
    for k in range(n):
        out[k] = core.output(0.0)
        core.advance(0.0)
    return out


@pytest.fixture(scope="module")
def white() -> np.ndarray:
    return _noise(seed=12345, std=1e-3)


# ---------------------------------------------------------------- quantisation
@pytest.mark.parametrize("counts", [4096, 2**16, 2**20, 360, 3])
def test_quantisation_is_exact_to_the_count(counts):
    """theta = (n + f) q with |f| < 1/2 reads exactly n q: the count's angle, bit for bit."""
    q = 2.0 * math.pi / counts
    assert resolution(counts) == q
    core = EncoderCore(counts_per_revolution=counts)
    rng = np.random.default_rng(counts)
    for n in [0, 1, -1, counts // 4, -counts, 3 * counts + 7, *rng.integers(-counts, counts, 200)]:
        for f in (-0.4999, -0.25, -1e-9, 0.0, 1e-9, 0.3, 0.4999):
            theta = (int(n) + f) * q
            assert core.quantise(theta) == int(n) * q, (n, f)


def test_quantisation_error_is_within_half_a_count_with_variance_q2_over_12():
    counts = 4096
    q = 2.0 * math.pi / counts
    core = EncoderCore(counts_per_revolution=counts)
    theta = np.random.default_rng(1).uniform(-math.pi, math.pi, N_SAMPLES)
    measured = np.array([core.quantise(x) for x in theta])
    error = measured - theta
    assert np.all(np.abs(error) <= q / 2 * (1 + 1e-12))
    # whole counts only: every reading is n q for an integer n, bit for bit
    np.testing.assert_array_equal(measured, np.round(measured / q) * q)
    # uniform on a half-open count: variance q^2/12, relative sd of the estimate 0.8/sqrt(n)
    assert np.var(error) / (q * q / 12) == pytest.approx(1.0, abs=Z * 0.9 / math.sqrt(N_SAMPLES))
    assert abs(np.mean(error)) < Z * q / math.sqrt(12 * N_SAMPLES)


def test_no_quantisation_passes_the_angle_through_exactly():
    core = EncoderCore(counts_per_revolution=0)
    for theta in (0.0, 1e-300, -0.123456789, math.pi / 2, 1e6):
        assert core.output(theta) == theta


def test_the_resting_link_reads_zero_and_a_bias_is_added_exactly():
    assert EncoderCore(4096).output(0.0) == 0.0
    assert EncoderCore(4096).output(-1e-9) == 0.0  # mid-tread: no flicker at rest
    q = 2 * math.pi / 4096
    assert EncoderCore(4096, bias=1e-4).output(2.2 * q) == 2 * q + 1e-4


# ----------------------------------------------------------------------- noise
def test_noise_mean_and_std_within_statistical_bounds(white):
    n, sigma = len(white), 1e-3
    assert abs(white.mean()) < Z * sigma / math.sqrt(n)
    # the sample sd of a normal has a standard error sigma / sqrt(2 n)
    assert abs(white.std(ddof=1) / sigma - 1.0) < Z / math.sqrt(2 * n)


def test_noise_is_normal_and_white(white):
    x = white / 1e-3
    assert stats.kstest(x, "norm").pvalue > 1e-4
    # the tails of a normal: P(|z| > 3) = 0.0027 (binomial bounds over n samples)
    tail = np.mean(np.abs(x) > 3.0)
    p = 2 * stats.norm.sf(3.0)
    assert abs(tail - p) < Z * math.sqrt(p * (1 - p) / len(x))
    for lag in (1, 2, 10, 1000):  # uncorrelated from sample to sample
        r = np.corrcoef(x[:-lag], x[lag:])[0, 1]
        assert abs(r) < Z / math.sqrt(len(x)), lag


def test_the_same_seed_gives_the_same_noise_bit_for_bit_and_seeds_are_independent(white):
    again = _noise(seed=12345, std=1e-3)
    np.testing.assert_array_equal(again, white)
    for other in (12346, 0, 2**31 - 1):
        x = _noise(seed=other, n=20_000, std=1e-3)
        r = np.corrcoef(x, white[:20_000])[0, 1]
        assert abs(r) < Z / math.sqrt(20_000), other


def test_noise_of_a_sample_depends_on_the_seed_and_the_index_only():
    """Random access: sample k is the same whether drawn first, last or twice."""
    key = stream_key(7)
    forward = [standard_normal(key, k) for k in range(500)]
    backward = [standard_normal(key, k) for k in reversed(range(500))][::-1]
    assert forward == backward
    core = EncoderCore(counts_per_revolution=0, noise_std=1.0, seed=7)
    for k in range(500):
        for _ in range(3):  # read three times within the sample: one draw
            assert core.output(0.0) == forward[k]
        core.advance(0.0)


#: SplitMix64's published outputs (Vigna's splitmix64.c; Rosetta Code, "Pseudo-random
#: numbers/Splitmix64"): state -> its first four 64-bit words.
SPLITMIX64_VECTORS = {
    0: (0xE220A8397B1DCDAF, 0x6E789E6AA1B965F4, 0x06C45D188009454F, None),
    1234567: (6457827717110365317, 3203168211198807973, 9817491932198370423,
              4593380528125082431),
}
_GAMMA = 0x9E3779B97F4A7C15


def _box_muller(a: int, b: int) -> float:
    """The documented transform of two words: top 53 bits, u1 in (0, 1], cosine branch."""
    u1 = (a // 2**11 + 1) / 2.0**53
    u2 = (b // 2**11) / 2.0**53
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@pytest.mark.parametrize("state", sorted(SPLITMIX64_VECTORS))
def test_the_noise_is_splitmix64_and_box_muller_from_the_published_words(state):
    """Sample k of stream ``key`` is Box-Muller of SplitMix64's words 2k+1 and 2k+2 from
    the state ``key``; the stream key of a seed is SplitMix64's finaliser of it (so the key
    of ``state + gamma`` is the state's first word)."""
    words = SPLITMIX64_VECTORS[state]
    assert standard_normal(state, 0) == _box_muller(words[0], words[1])
    if words[3] is not None:
        assert standard_normal(state, 1) == _box_muller(words[2], words[3])
    assert stream_key((state + _GAMMA) % 2**64) == words[0]


def test_the_noise_is_added_to_the_counts_angle_and_the_bias():
    q = 2 * math.pi / 1024
    core = EncoderCore(1024, noise_std=1e-4, seed=9, bias=-2e-5)
    key = stream_key(9)
    for k, theta in enumerate((0.7, 0.7 + 0.4 * q, -1.3)):
        expected = math.floor(theta / q + 0.5) * q - 2e-5 + 1e-4 * standard_normal(key, k)
        assert core.output(theta) == expected
        core.advance(theta)


# ----------------------------------------------------------------------- delay
def test_one_step_delay_delivers_the_previous_acquisition():
    thetas = np.sin(np.linspace(0.0, 6.0, 400)) * 1.5
    now = EncoderCore(4096, noise_std=2e-4, seed=3, bias=1e-5)
    late = EncoderCore(4096, noise_std=2e-4, seed=3, bias=1e-5, delay_steps=1)
    y0, y1 = [], []
    for theta in thetas:
        y0.append(now.output(theta))
        y1.append(late.output(theta))
        now.advance(theta)
        late.advance(theta)
    assert y1[0] == y0[0]  # the start: as if read before it
    assert y1[1:] == y0[:-1]


def test_the_cores_defaults_are_the_fmus_declared_ones():
    from flexlink.fmus.encoder.slave import VARIABLES

    start = {v.name: v.start for v in VARIABLES}
    core, given = EncoderCore(), EncoderCore(**{k: start[k] for k in (
        "counts_per_revolution", "noise_std", "seed", "bias", "delay_steps")})
    assert core.step_angle == given.step_angle == 2 * math.pi / 4096
    noisy = EncoderCore(counts_per_revolution=0, noise_std=1.0)  # the default seed, 0
    assert noisy.output(0.0) == standard_normal(stream_key(start["seed"]), 0)
    assert (core.noise_std, core.bias, core.delay_steps) == (0.0, 0.0, 0)


# ----------------------------------------------------------------------- errors
@pytest.mark.parametrize(("kwargs", "names"), [
    ({"counts_per_revolution": -1}, ["counts_per_revolution"]),
    ({"noise_std": -1e-3}, ["noise_std"]),
    ({"counts_per_revolution": -4096, "noise_std": math.nan}, ["counts_per_revolution",
                                                              "noise_std"]),
    ({"delay_steps": 2}, ["delay_steps"]),
])
def test_bad_parameters_are_errors_naming_them(kwargs, names):
    with pytest.raises(ValueError) as err:
        EncoderCore(**kwargs)
    for name in names:
        assert f"{name} = " in str(err.value)


def test_every_problem_is_reported_in_one_message_in_the_documented_words():
    with pytest.raises(ValueError) as err:
        EncoderCore(counts_per_revolution=-1, noise_std=-0.5, bias=math.inf, delay_steps=3)
    assert str(err.value) == (
        "counts_per_revolution = -1: must be a positive number of counts, or 0 for no "
        "quantisation; noise_std = -0.5: must be >= 0 (a standard deviation); "
        "bias = inf: must be finite; delay_steps = 3: allowed are 0 and 1")
