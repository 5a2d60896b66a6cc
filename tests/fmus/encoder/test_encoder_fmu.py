"""The encoder FMU through fmpy: model description, agreement with the core, noise that
does not depend on how the master drives it, errors at initialisation naming the parameter."""

from __future__ import annotations

import math

import numpy as np
import pytest
from flexlink.fmus.encoder.core import EncoderCore
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from ..helpers import Instance, instance

STEP = 1e-3
NOISY = {"counts_per_revolution": 4096, "noise_std": 3e-4, "seed": 42, "bias": 2e-4}


def _theta(k: int) -> float:
    return 1.5 * math.sin(2.0 * k * STEP) + 0.01 * math.sin(40.0 * k * STEP)


def _run(inst: Instance, n: int, reads: int = 1) -> list[float]:
    out = []
    for k in range(n):
        inst.set(theta=_theta(k))
        for _ in range(reads):
            value = inst.get("theta_measured")[0]
        out.append(value)
        inst.slave.doStep(k * STEP, STEP)
    return out


def test_model_description(encoder_fmu):
    assert validate_fmu(str(encoder_fmu)) == []
    md = read_model_description(str(encoder_fmu))
    assert md.coSimulation.modelIdentifier == "FlexlinkEncoder"
    by_name = {v.name: v for v in md.modelVariables}
    assert by_name["theta"].causality == "input" and by_name["theta"].unit == "rad"
    out, stamp = md.outputs
    assert out.variable.name == "theta_measured"
    assert [d.name for d in out.dependencies] == ["theta"]
    assert stamp.variable.name == "measured_time"
    assert [d.name for d in stamp.dependencies] == ["theta_time"]
    ranges = {n: (v.type, v.start, v.min, v.max) for n, v in by_name.items()
              if v.causality == "parameter"}
    assert ranges["counts_per_revolution"] == ("Integer", "4096", "0", str(2**30))
    assert ranges["noise_std"][::2] == ("Real", "0")
    assert ranges["seed"] == ("Integer", "0", "0", str(2**31 - 1))
    assert ranges["delay_steps"] == ("Integer", "0", "0", "1")
    assert float(ranges["bias"][2]) == -math.pi and float(ranges["bias"][3]) == math.pi


@pytest.mark.covers("FlexlinkEncoder.measured_time")
@pytest.mark.parametrize("delay", [0, 1])
def test_the_stamp_passed_on_is_that_of_the_sample_delivered(encoder_fmu, delay):
    """measured_time is the theta_time of the input the delivered count was taken from:
    the current one, or with delay_steps = 1 the one of the step before (the first at
    the start)."""
    with instance(encoder_fmu, "enc", delay_steps=delay) as enc:
        stamps = []
        for k in range(6):
            enc.set(theta=0.01 * k, theta_time=k * STEP)
            stamps.append(enc.get("measured_time")[0])
            enc.slave.doStep(k * STEP, STEP)
    expected = [max(k - delay, 0) * STEP for k in range(6)]
    np.testing.assert_allclose(stamps, expected, rtol=0, atol=1e-15)


def test_the_fmu_measures_as_its_core_does_bit_for_bit(encoder_fmu):
    core = EncoderCore(**NOISY, delay_steps=1)
    with instance(encoder_fmu, "enc", **NOISY, delay_steps=1) as enc:
        got = _run(enc, 300)
    want = []
    for k in range(300):
        want.append(core.output(_theta(k)))
        core.advance(_theta(k))
    assert got == want
    assert np.ptp(np.diff(got)) > 0  # the noise is there


def test_the_noise_does_not_depend_on_how_the_master_reads(encoder_fmu):
    """Outputs read once or three times per step, inputs set twice: the same samples."""
    with instance(encoder_fmu, "once", **NOISY) as once:
        first = _run(once, 200)
    with instance(encoder_fmu, "thrice", **NOISY) as thrice:
        out = []
        for k in range(200):
            thrice.set(theta=0.0)
            thrice.get("theta_measured")
            thrice.set(theta=_theta(k))
            out += [thrice.get("theta_measured")[0] for _ in range(3)][-1:]
            thrice.slave.doStep(k * STEP, STEP)
    assert out == first


def test_same_seed_same_outputs_other_seed_other_noise(encoder_fmu):
    runs = {}
    for name, seed in (("a", 42), ("b", 42), ("c", 43)):
        with instance(encoder_fmu, name, **{**NOISY, "seed": seed}) as enc:
            runs[name] = np.array(_run(enc, 500))
    np.testing.assert_array_equal(runs["a"], runs["b"])
    assert np.count_nonzero(runs["a"] != runs["c"]) > 490


def test_a_restored_state_replays_the_same_noise(encoder_fmu):
    with instance(encoder_fmu, "state", **NOISY) as enc:
        _run(enc, 50)
        state = enc.slave.getFMUstate()
        ahead = [enc.get("theta_measured")[0]]
        for k in range(50, 80):
            enc.set(theta=_theta(k))
            ahead.append(enc.get("theta_measured")[0])
            enc.slave.doStep(k * STEP, STEP)
        enc.slave.setFMUstate(state)
        again = [enc.get("theta_measured")[0]]
        for k in range(50, 80):
            enc.set(theta=_theta(k))
            again.append(enc.get("theta_measured")[0])
            enc.slave.doStep(k * STEP, STEP)
        enc.slave.freeFMUstate(state)
    assert again == ahead


def _initialisation_error(fmu, **params) -> str:
    inst = Instance(fmu, "bad")
    inst.slave.setupExperiment(startTime=0.0)
    inst.slave.enterInitializationMode()
    inst.set(**params)
    with pytest.raises(FMICallException) as err:
        inst.slave.exitInitializationMode()
    assert err.value.status == 3  # fmi2Error
    inst.slave.freeInstance()
    return " ".join(text for status, text in inst.messages if status == 3)


@pytest.mark.parametrize(("params", "fragments"), [
    ({"counts_per_revolution": -1},
     ["counts_per_revolution = -1: must be a positive number of counts per revolution, or 0"]),
    ({"noise_std": -1e-4}, ["noise_std = -0.0001: must be >= 0 (a standard deviation)"]),
    ({"counts_per_revolution": -4096, "noise_std": -1.0, "delay_steps": 2},
     ["3 invalid parameter(s)", "counts_per_revolution = -4096", "noise_std = -1.0",
      "delay_steps = 2: must be in [0, 1]"]),
    ({"noise_std": math.inf}, ["noise_std = inf: not finite"]),
])
def test_bad_parameters_are_an_error_at_initialisation_naming_them(encoder_fmu, params,
                                                                  fragments):
    text = _initialisation_error(encoder_fmu, **params)
    for fragment in fragments:
        assert fragment in text


def test_zero_counts_and_zero_noise_are_valid(encoder_fmu):
    with instance(encoder_fmu, "ideal", counts_per_revolution=0) as enc:
        got = _run(enc, 20)
    assert got == [_theta(k) for k in range(20)]


def test_a_non_finite_angle_is_an_error(encoder_fmu):
    inst = Instance(encoder_fmu, "nan")
    inst.initialize()
    with pytest.raises(FMICallException):
        inst.set(theta=math.nan)
    assert any("input theta = nan" in text for status, text in inst.messages if status == 3)
    inst.slave.freeInstance()


@pytest.mark.covers("FlexlinkEncoder.theta_measured", "FlexlinkEncoder.counts_per_revolution=1000",
                    "FlexlinkEncoder.bias=0.0003", "FlexlinkEncoder.delay_steps=1")
def test_each_parameter_does_what_it_says_against_numpy(encoder_fmu):
    """Without noise: the count's angle of the previous sample plus the bias, computed here
    with numpy (round half up on theta / q); the first sample is that of the start."""
    n, bias = 1000, 3e-4
    q = 2 * np.pi / n
    with instance(encoder_fmu, "params", counts_per_revolution=n, bias=bias,
                  delay_steps=1) as enc:
        got = np.array(_run(enc, 300))
    theta = np.array([_theta(k) for k in range(300)])
    counted = np.floor(theta / q + 0.5) * q + bias
    np.testing.assert_allclose(got[1:], counted[:-1], rtol=0, atol=1e-15)
    assert got[0] == pytest.approx(counted[0], abs=1e-15)
    assert np.abs(got[1:] - theta[1:]).max() > q / 2  # the delay is really there


@pytest.mark.covers("FlexlinkEncoder.noise_std=0.002", "FlexlinkEncoder.seed=77")
def test_the_noise_has_its_standard_deviation_and_follows_the_seed(encoder_fmu):
    """No counts: measured - theta is the noise; over 20000 samples its mean and standard
    deviation are within 4.5 standard errors of 0 and noise_std; seed 77 repeats itself and
    differs from seed 78."""
    std, count = 2e-3, 20_000
    runs = {}
    for seed in (77, 77, 78):
        with instance(encoder_fmu, f"noise{seed}", counts_per_revolution=0, noise_std=std,
                      seed=seed) as enc:
            runs.setdefault(seed, []).append(np.array(_run(enc, count)))
    noise = runs[77][0] - np.array([_theta(k) for k in range(count)])
    assert abs(noise.mean()) < 4.5 * std / np.sqrt(count)
    assert abs(noise.std(ddof=1) / std - 1) < 4.5 / np.sqrt(2 * count)
    np.testing.assert_array_equal(runs[77][0], runs[77][1])
    assert np.count_nonzero(runs[77][0] != runs[78][0]) > 0.99 * count
