"""Summary metrics and communication points against analytic cases (no FMU)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from flexlink.orchestrator.master import RunResult, communication_points, step_length
from flexlink.orchestrator.metrics import (
    NEVER_SETTLED,
    REST_FROM,
    SETTLED,
    TOO_SHORT,
    RunningRms,
    SettlingTime,
    Summary,
    settling_time,
    settling_verdict,
    summarise,
)

DT = 1e-3


# ------------------------------------------------------------- settling time
@pytest.mark.parametrize(("band", "expected"), [(0.02, math.log(50.0)), (0.05, math.log(20.0)),
                                                (0.10, math.log(10.0))])
def test_first_order_settles_at_ln_of_one_over_the_band(band, expected):
    """1 - exp(-t) stays within band of 1 from t = ln(1/band): the metric returns the
    first sample at or after it (within one sample)."""
    t = np.arange(0, 10.0 + DT / 2, DT)
    got = settling_time(t, 1.0 - np.exp(-t), 1.0, band)
    assert expected <= got <= expected + DT
    # in seconds, on the time axis given (a signal sampled at 2 ms settles at the same time)
    coarse = settling_time(t[::2], 1.0 - np.exp(-t[::2]), 1.0, band)
    assert expected <= coarse <= expected + 2 * DT


def test_settling_band_is_relative_to_the_target():
    t = np.arange(0, 10.0 + DT / 2, DT)
    got = settling_time(t, 3.0 * (1.0 - np.exp(-t)), 3.0)  # 2 % of 3 is 0.06
    assert math.log(50.0) <= got <= math.log(50.0) + DT
    negative = settling_time(t, -3.0 * (1.0 - np.exp(-t)), -3.0)
    assert negative == got


def test_a_signal_that_ends_outside_the_band_never_settles():
    t = np.arange(0, 2.0, DT)
    assert settling_time(t, 1.0 - np.exp(-t), 1.0) is None  # 1 - e^-2 = 0.865
    assert settling_time(t, np.ones_like(t), 1.0) == 0.0  # settled from the start


@pytest.mark.parametrize(("stop", "rate", "verdict"), [
    (5.0, 0.5, NEVER_SETTLED),     # 1 - e^-t/2 enters the 2 % band at 2 ln 50 = 7.8 s: ...
    (10.0, 0.5, SETTLED),          # ... in a run that lasts so long
    (2.0, 1.0, TOO_SHORT),         # ends outside before REST_FROM: still on its way
    (REST_FROM, 0.5, TOO_SHORT),   # ending at REST_FROM itself is not past it
    (2.0, 5.0, SETTLED),           # a short run that settled (ln 50 / 5 = 0.78 s) did
])
def test_a_missing_settling_time_says_whether_the_run_was_long_enough(stop, rate, verdict):
    """The verdict from the summary of 1 - exp(-rate t): settled when it has a settling
    time; else too short to tell when the run ends by REST_FROM, never settled after."""
    t = np.arange(0.0, stop + DT / 2, DT)
    y = 1.0 - np.exp(-rate * t)
    summary = summarise(RunResult(["p.theta"], t, y[:, None]), {"plant": "p"}, 1.0)
    assert summary["settling"] == verdict
    assert (summary["settling_time"] is None) == (verdict != SETTLED)
    assert settling_verdict(summary["settling_time"], float(t[-1])) == verdict


def test_no_set_point_has_no_settling_verdict():
    t = np.arange(0.0, 1.0, DT)
    summary = summarise(RunResult(["p.theta"], t, t[:, None]), {"plant": "p"}, None)
    assert summary["settling_time"] is None and summary["settling"] is None


def test_underdamped_settling_is_the_last_exit_from_the_band():
    """y = 1 - exp(-zeta wn t) (cos wd t + zeta/sqrt(1-zeta^2) sin wd t): the error is
    exp(-zeta wn t)/sqrt(1-zeta^2) cos(wd t - phi); the last exit from the 2 % band is a
    root of |error| = 0.02 before the envelope drops below it."""
    zeta, wn = 0.2, 5.0
    wd = wn * math.sqrt(1 - zeta**2)
    t = np.arange(0, 20.0, 1e-4)
    y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2)
                                      * np.sin(wd * t))
    got = settling_time(t, y, 1.0)
    envelope_exit = math.log(1 / (0.02 * math.sqrt(1 - zeta**2))) / (zeta * wn)
    assert got < envelope_exit  # the oscillation is inside before the envelope is
    assert envelope_exit - got < math.pi / wd  # ...by less than half a period
    error = lambda s: math.exp(-zeta * wn * s) / math.sqrt(1 - zeta**2) * math.cos(  # noqa: E731
        wd * s - math.atan2(zeta, math.sqrt(1 - zeta**2)))
    assert abs(abs(error(got - 1e-4)) - 0.02) < 2e-4  # the sample before is on the edge


# ------------------------------------------------------------------- summary
def _result(t, **signals) -> RunResult:
    columns = list(signals)
    return RunResult(columns, t, np.column_stack([signals[c] for c in columns]))


def _second_order(t, zeta, wn):
    wd = wn * math.sqrt(1 - zeta**2)
    return 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2)
                                         * np.sin(wd * t))


@pytest.mark.parametrize("zeta", [0.2, 0.5, 0.7])
def test_overshoot_of_a_second_order_response(zeta):
    """Peak overshoot exp(-pi zeta / sqrt(1 - zeta^2)), in % of theta_d."""
    t = np.arange(0, 5.0, 1e-4)
    theta_d = 2.0
    theta = theta_d * _second_order(t, zeta, 8.0)
    zeros = np.zeros_like(t)
    run = _result(t, **{"plant.theta": theta, "plant.tip_deflection": zeros})
    summary = summarise(run, {"plant": "plant"}, theta_d)
    expected = 100.0 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))
    assert summary["overshoot"] == pytest.approx(expected, rel=1e-6)
    # towards a negative set-point the overshoot is below it
    mirrored = summarise(_result(t, **{"plant.theta": -theta, "plant.tip_deflection": zeros}),
                         {"plant": "plant"}, -theta_d)
    assert mirrored["overshoot"] == pytest.approx(expected, rel=1e-6)


def test_no_overshoot_is_zero_not_negative():
    t = np.arange(0, 10.0, DT)
    run = _result(t, **{"plant.theta": 1.0 - np.exp(-t), "plant.tip_deflection": 0 * t})
    summary = summarise(run, {"plant": "plant"}, 1.0)
    assert summary["overshoot"] == 0.0
    assert math.log(50.0) <= summary["settling_time"] <= math.log(50.0) + DT
    assert summary["final_time"] == pytest.approx(t[-1])


def test_peaks_and_estimation_errors_by_hand():
    t = np.arange(0, 1.0 + DT / 2, DT)
    tip = 0.003 * np.sin(2 * math.pi * 7 * t)
    tip[400] = -0.0045  # the largest magnitude is a negative sample
    tau = 100.0 * np.cos(3 * t)
    tau[700] = -250.0
    true = {"theta": 0.5 * t, "q1": 1e-3 * np.sin(t), "theta_dot": 0 * t + 0.5,
            "q1_dot": 1e-3 * np.cos(t)}
    error = {"theta": 1e-5, "q1": -2e-5, "theta_dot": 3e-3, "q1_dot": -4e-3}
    signals = {"plant.theta": true["theta"], "plant.tip_deflection": tip,
               "controller.tau": tau}
    for name in true:
        signals[f"plant.{name}"] = true[name]
        est = true[name] + error[name] * np.cos(5 * t)  # |error| = its amplitude at t = 0
        est[50] += 10.0  # before 0.1 s: not counted
        est[500] = true[name][500] + 2 * error[name]  # the largest one after 0.1 s
        signals[f"observer.{name}_hat"] = est
    summary = summarise(_result(t, **signals),
                        {"plant": "plant", "controller": "controller", "observer": "observer"},
                        theta_d=None)
    assert summary["max_abs_tip_deflection"] == 0.0045
    assert summary["max_abs_torque"] == 250.0
    for name, amplitude in error.items():
        assert summary["max_abs_estimation_error"][name] == pytest.approx(
            2 * abs(amplitude), rel=1e-9)
    assert summary["settling_time"] is None and summary["overshoot"] is None
    # the skip is a parameter: from 0.04 s the kick at 0.05 s counts
    late = summarise(_result(t, **signals), {"plant": "plant", "observer": "observer"},
                     theta_d=None, skip=0.04)
    assert late["max_abs_estimation_error"]["theta"] == pytest.approx(10.0, rel=1e-3)
    assert late["max_abs_torque"] is None  # no controller role


# -------------------------------------------------------- communication points
def test_a_shorter_last_step_lands_exactly_on_the_stop_time():
    times = communication_points(0.003, 0.01)
    np.testing.assert_allclose(times, [0.0, 0.003, 0.006, 0.009, 0.01], rtol=0, atol=1e-15)
    assert times[-1] == 0.01
    assert [step_length(times, k, 0.003) for k in range(3)] == [0.003] * 3
    assert step_length(times, 3, 0.003) == pytest.approx(0.001, rel=1e-12)


@pytest.mark.parametrize(("step", "stop", "count"), [(0.1, 0.3, 4), (1e-3, 5.0, 5001),
                                                     (0.2, 1.0, 6), (1e-3, 0.0105, 12)])
def test_the_last_point_is_the_stop_time_exactly(step, stop, count):
    """k * step may round past the stop time (3 * 0.1 = 0.30000000000000004); a master
    must not step beyond the stopTime it gave fmi2SetupExperiment."""
    times = communication_points(step, stop)
    assert len(times) == count
    assert times[-1] == stop
    assert np.all(np.diff(times) > 0)
    assert sum(step_length(times, k, step) for k in range(count - 1)) == pytest.approx(
        stop, rel=1e-12)


def test_a_sample_on_the_band_edge_is_inside():
    """|y - target| <= band |target| (binary-exact values: 0.5 is on the edge of 50 %)."""
    t = np.arange(4.0)
    assert settling_time(t, np.array([0.0, 0.5, 1.5, 1.0]), 1.0, band=0.5) == 1.0
    assert settling_time(t, np.array([0.0, 0.25, 1.5, 1.0]), 1.0, band=0.5) == 2.0


def test_summary_without_a_plant_or_without_points():
    empty_keys = {"settling_time": None, "overshoot": None, "max_abs_tip_deflection": None,
                  "max_abs_torque": None, "max_abs_estimation_error": None,
                  "rms_torque_at_rest": None, "rms_tip_deflection_at_rest": None,
                  "settling": None}
    t = np.arange(0, 1.0, DT)
    run = _result(t, **{"plant.theta": t, "plant.tip_deflection": t})
    assert summarise(run, {}, 1.0) == {**empty_keys, "final_time": pytest.approx(t[-1])}
    nothing = _result(t[:0], **{"plant.theta": t[:0], "plant.tip_deflection": t[:0]})
    assert summarise(nothing, {"plant": "plant"}, 1.0) == {**empty_keys, "final_time": None}


def test_estimation_errors_start_strictly_after_skip_and_report_non_finite_as_none():
    t = np.arange(0, 1.0 + DT / 2, DT)
    assert t[100] == 0.1
    signals = {"plant.theta": 0 * t, "plant.tip_deflection": 0 * t}
    for name in ("theta", "q1", "theta_dot", "q1_dot"):
        signals[f"plant.{name}"] = 0 * t
        signals[f"observer.{name}_hat"] = 1e-6 + 0 * t
    signals["observer.theta_hat"][100] = 5.0  # at t = skip: not counted
    signals["observer.q1_hat"][300] = np.nan  # a diverged estimate: no number
    signals["observer.q1_dot_hat"][400] = np.inf
    roles = {"plant": "plant", "observer": "observer"}
    errors = summarise(_result(t, **signals), roles, None)["max_abs_estimation_error"]
    assert errors == {"theta": pytest.approx(1e-6), "q1": None, "theta_dot": pytest.approx(1e-6),
                      "q1_dot": None}
    # a run that ends before the skip has no estimation error at all
    short = summarise(_result(t[:50], **{k: v[:50] for k, v in signals.items()}), roles, None)
    assert short["max_abs_estimation_error"] == {"theta": None, "q1": None, "theta_dot": None,
                                                 "q1_dot": None}


def test_a_stop_time_just_past_a_point_gets_its_own_short_step():
    times = communication_points(1e-3, 1.0 + 5e-7)
    assert len(times) == 1002 and times[-2] == pytest.approx(1.0, abs=1e-15)
    assert times[-1] == 1.0 + 5e-7
    assert step_length(times, 1000, 1e-3) == pytest.approx(5e-7, rel=1e-6)


# ------------------------------------------------------------- at-rest RMS
def test_running_rms_is_the_rms_after_its_start_whatever_the_blocks():
    t = np.arange(5001) * 1e-3
    y = 3.0 * np.sin(2 * np.pi * 50.0 * t) + np.where(t > 3.5, 0.0, 100.0)
    whole = RunningRms(3.5)
    whole.update(t, y)
    blocks = RunningRms(3.5)
    for start in range(0, len(t), 333):
        blocks.update(t[start:start + 333], y[start:start + 333])
    # a sine over whole periods: amplitude / sqrt(2); the large values before 3.5 s excluded
    assert whole.value == pytest.approx(3.0 / math.sqrt(2), rel=1e-3)
    assert blocks.value == pytest.approx(whole.value, rel=1e-13)
    assert RunningRms(10.0).value is None


def test_summary_reports_torque_and_tip_rms_at_rest():
    roles = {"plant": "p", "controller": "c"}
    columns = ["p.theta", "p.tip_deflection", "c.tau"]
    t = np.arange(4001) * 1e-3
    tip = np.where(t > REST_FROM, 2e-4, 5e-3)
    tau = np.where(t > REST_FROM, -7.0, 150.0)
    values = np.column_stack([np.full_like(t, 1.0), tip, tau])
    summary = Summary(roles, theta_d=1.0)
    summary.start(columns)
    summary.block(t[:3600], values[:3600])
    summary.block(t[3600:], values[3600:])
    metrics = summary.result()
    assert metrics["rms_torque_at_rest"] == pytest.approx(7.0, rel=1e-14)
    assert metrics["rms_tip_deflection_at_rest"] == pytest.approx(2e-4, rel=1e-14)
    assert metrics["max_abs_torque"] == 150.0
    short = Summary(roles, theta_d=1.0)
    short.start(columns)
    short.block(t[:3000], values[:3000])
    assert short.result()["rms_torque_at_rest"] is None  # the run ended before rest


# ------------------------------------------------------------ streamed in blocks
def _blocks(n: int, sizes=(0, 1, 7, 0, 1, 400, 2, 1)):
    """Uneven block boundaries over ``n`` points (empty and one-point blocks included)."""
    edges, at = [0], 0
    for size in sizes * (n // sum(sizes) + 1):
        at = min(n, at + size)
        edges.append(at)
    return list(zip(edges[:-1], edges[1:], strict=True))


@pytest.mark.parametrize("theta_d", [1.0, -1.0])
def test_a_summary_fed_in_uneven_blocks_is_the_summary_of_the_whole_run(theta_d):
    """Every peak, the overshoot and a non-finite estimate lie in an early block; the
    results are those of one block, and of the values worked out by hand."""
    t = np.arange(0, 5.0 + DT / 2, DT)
    theta = theta_d * (1.0 - np.exp(-3.0 * t))
    theta[300] = 1.3 * theta_d  # the overshoot, early
    tip = 1e-4 * np.sin(t)
    tip[20] = -0.008  # the peaks, early
    tau = np.cos(t)
    tau[21] = 300.0
    signals = {"plant.theta": theta, "plant.tip_deflection": tip, "controller.tau": tau}
    for name in ("q1", "theta_dot", "q1_dot"):
        signals[f"plant.{name}"] = 0 * t
        signals[f"observer.{name}_hat"] = 1e-6 * np.cos(t)
    signals["observer.q1_hat"][3000] = np.nan  # a late block, after finite errors
    single = next(b for b, e in _blocks(len(t)) if e - b == 1 and t[b] > 0.1)
    signals["observer.theta_dot_hat"][single] = 0.5  # the largest error, a one-point block
    roles = {"plant": "plant", "controller": "controller", "observer": "observer"}
    run = _result(t, **signals)
    whole = summarise(run, roles, theta_d, rest_from=1.0)
    streamed = Summary(roles, theta_d, rest_from=1.0)
    assert streamed.metrics == {}
    streamed.start(run.columns)
    for begin, end in _blocks(len(t)):
        streamed.block(run.time[begin:end], run.values[begin:end])
    streamed.finish()
    assert streamed.metrics == streamed.result()
    rms = ("rms_torque_at_rest", "rms_tip_deflection_at_rest")  # sums in another order
    assert {k: v for k, v in streamed.metrics.items() if k not in rms} == \
        {k: v for k, v in whole.items() if k not in rms}
    for key in rms:
        assert streamed.metrics[key] == pytest.approx(whole[key], rel=1e-13)
    assert whole["overshoot"] == pytest.approx(30.0, rel=1e-12)
    assert whole["max_abs_tip_deflection"] == 0.008
    assert whole["max_abs_torque"] == 300.0
    assert whole["max_abs_estimation_error"] == {"q1": None, "theta_dot": 0.5,
                                                 "q1_dot": pytest.approx(1e-6, rel=1e-3)}
    # the torque after rest_from = 1 s is cos(t): its RMS over (1, 5] s by hand
    late = t > 1.0
    assert whole["rms_torque_at_rest"] == pytest.approx(
        math.sqrt(np.mean(np.cos(t[late]) ** 2)), rel=1e-12)
    assert whole["settling_time"] == pytest.approx(math.log(50.0) / 3.0, abs=DT)


def test_the_default_skip_of_the_estimation_errors_is_0_1_s():
    t = np.arange(0, 1.0 + DT / 2, DT)
    signals = {"plant.theta": 0 * t, "plant.q1": 0 * t, "observer.q1_hat": 1e-6 + 0 * t}
    signals["observer.q1_hat"][99] = 1.0  # t = 0.099 s
    roles = {"plant": "plant", "observer": "observer"}
    summary = Summary(roles, None)
    run = _result(t, **signals)
    summary.start(run.columns)
    summary.block(run.time, run.values)
    assert summary.result()["max_abs_estimation_error"] == {"q1": pytest.approx(1e-6)}


def test_without_an_observer_there_is_no_estimation_error_entry():
    t = np.arange(0, 1.0 + DT / 2, DT)
    run = _result(t, **{"plant.theta": t, "plant.q1": t, "controller.tau": t})
    summary = summarise(run, {"plant": "plant", "controller": "controller"}, 1.0)
    assert summary["max_abs_estimation_error"] is None
    assert summary["max_abs_torque"] == 1.0


def test_settling_in_one_point_blocks_and_on_the_last_but_one_point():
    t = np.arange(6.0)
    y = np.array([0.0, 0.5, 1.0, 1.0, 0.2, 1.0])  # leaves the band at the last but one
    assert settling_time(t, y, 1.0) == 5.0
    reducer = SettlingTime(1.0)
    for k in range(len(t)):
        reducer.update(t[k:k + 1], y[k:k + 1])
    assert reducer.value == 5.0
    reducer.update(np.array([6.0]), np.array([0.0]))  # one point outside at the end
    assert reducer.value is None
