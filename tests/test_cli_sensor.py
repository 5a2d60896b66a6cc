"""``flexlink cosim run --sensor``: the ideal sensor changes nothing, the encoder is placed
between plant and observer with its parameters through ``--param sensor.NAME=VALUE``."""

from __future__ import annotations

import csv
import os

import numpy as np
import pytest
from click.testing import CliRunner

from flexlink.cli import main

from .orchestrator.test_system import _WITHOUT_SENSOR


@pytest.fixture(scope="module")
def runner(fmu_cache):
    os.environ["FLEXLINK_CACHE"] = str(fmu_cache)
    return CliRunner()


def _run(runner, out, *args):
    result = runner.invoke(main, ["cosim", "run", "--out", str(out), "--rerun", "off", *args])
    return result


def _columns(path) -> dict[str, np.ndarray]:
    with open(path) as fh:
        rows = list(csv.reader(fh))
    data = np.array(rows[1:], dtype=float)
    return {name: data[:, i] for i, name in enumerate(rows[0])}


@pytest.fixture(scope="module")
def ideal_run(runner, tmp_path_factory):
    out = tmp_path_factory.mktemp("ideal") / "run"
    result = _run(runner, out, "--sensor", "ideal")
    assert result.exit_code == 0, result.output
    return out


def test_an_ideal_sensor_run_is_the_run_of_the_system_without_a_sensor(runner, ideal_run,
                                                                      tmp_path):
    """The default job, byte for byte: --sensor ideal, no --sensor, and the closed loop
    written out by hand as it was before sensors existed."""
    from flexlink.orchestrator.system import parse_system

    plain = tmp_path / "plain"
    assert _run(runner, plain).exit_code == 0
    by_hand = tmp_path / "system.toml"
    by_hand.write_text(parse_system(_WITHOUT_SENSOR).to_toml())
    from_file = tmp_path / "from-file"
    result = _run(runner, from_file, "--config", str(by_hand))
    assert result.exit_code == 0, result.output
    want = (ideal_run / "results.csv").read_bytes()
    assert (plain / "results.csv").read_bytes() == want
    assert (from_file / "results.csv").read_bytes() == want
    assert (plain / "config.toml").read_text() == (ideal_run / "config.toml").read_text()
    assert "sensor" not in (ideal_run / "config.toml").read_text()


def test_an_encoder_without_counts_noise_bias_or_delay_is_transparent(runner, ideal_run,
                                                                     tmp_path):
    """With the observer of the ideal run (an encoder's own default is the Kalman kind)."""
    out = tmp_path / "transparent"
    result = _run(runner, out, "--sensor", "encoder", "--param", "observer.kind=luenberger",
                  "--param", "sensor.counts_per_revolution=0")
    assert result.exit_code == 0, result.output
    got, want = _columns(out / "results.csv"), _columns(ideal_run / "results.csv")
    assert set(got) - set(want) == {"sensor.theta_measured", "sensor.measured_time"}
    np.testing.assert_array_equal(got["sensor.theta_measured"], got["plant.theta"])
    # flexlink's Gauss-Seidel run leaves the time stamps open: none to pass on
    assert np.all(got["sensor.measured_time"] == -1.0)
    for name in want:  # every signal of the loop, bit for bit
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)


def test_behind_the_default_encoder_the_default_job_is_quiet_at_rest(runner, ideal_run,
                                                                    tmp_path):
    """`cosim run --sensor encoder` (12 bits): the observer is the Kalman kind told the
    encoder's resolution, within issue 15's bounds at rest (torque RMS <= 11 N m, tip
    RMS <= 0.6 mm) and settling within 5 % of the ideal-sensor run; the same run as the
    kind and the resolution given by hand."""
    import json

    out, by_hand = tmp_path / "default", tmp_path / "by-hand"
    result = _run(runner, out, "--sensor", "encoder", "--json")
    assert result.exit_code == 0, result.output
    config = (out / "config.toml").read_text()
    assert 'kind = "kalman"' in config and "counts_per_revolution" not in config
    resolution = 2 * np.pi / 4096
    assert f"measurement_resolution = {resolution!r}" in config
    summary = json.loads((out / "summary.json").read_text())
    ideal = json.loads((ideal_run / "summary.json").read_text())
    assert summary["rms_torque_at_rest"] <= 11.0
    assert summary["rms_tip_deflection_at_rest"] <= 0.6e-3
    assert abs(summary["settling_time"] / ideal["settling_time"] - 1) <= 0.05
    result = _run(runner, by_hand, "--sensor", "encoder", "--param", "observer.kind=kalman",
                  "--param", f"observer.measurement_resolution={resolution!r}")
    assert result.exit_code == 0, result.output
    assert (by_hand / "results.csv").read_bytes() == (out / "results.csv").read_bytes()


def test_the_encoder_measures_whole_counts_and_the_loop_still_settles(runner, tmp_path):
    out = tmp_path / "coarse"
    result = _run(runner, out, "--sensor", "encoder", "--stop", "3",
                  "--param", "sensor.counts_per_revolution=1024", "--json")
    assert result.exit_code == 0, result.output
    signals = _columns(out / "results.csv")
    q = 2 * np.pi / 1024
    measured, theta = signals["sensor.theta_measured"], signals["plant.theta"]
    np.testing.assert_array_equal(measured, np.round(measured / q) * q)
    assert np.max(np.abs(measured - theta)) <= q / 2 * (1 + 1e-12)
    assert 'fmu = "encoder"' in (out / "config.toml").read_text()
    assert "counts_per_revolution = 1024" in (out / "config.toml").read_text()


@pytest.mark.parametrize(("args", "fragments"), [
    (["--param", "sensor.noise_std=1e-3"],
     ["unknown instance 'sensor'", "--sensor encoder places one"]),
    (["--sensor", "encoder", "--param", "sensor.counts_per_revolution=-1",
      "--param", "sensor.noise_std=-0.1"],
     ["sensor.counts_per_revolution = -1: must be a positive number of counts",
      "sensor.noise_std = -0.1: must be >= 0 (a standard deviation)"]),
    (["--sensor", "resolver"], ["'resolver' is not one of 'ideal', 'encoder'"]),
])
def test_bad_sensor_options_are_refused_before_anything_runs(runner, tmp_path, args,
                                                              fragments):
    out = tmp_path / "never"
    result = _run(runner, out, *args)
    assert result.exit_code == 2, result.output
    for fragment in fragments:
        assert fragment in result.output
    assert not out.exists()


def test_a_config_file_is_not_combined_with_sensor(runner, ideal_run, tmp_path):
    result = _run(runner, tmp_path / "x", "--config", str(ideal_run / "config.toml"),
                  "--sensor", "encoder")
    assert result.exit_code == 2
    assert "--plant-modes or --sensor" in result.output


def test_the_measured_angle_is_streamed_to_rerun(runner, tmp_path):
    import rerun.chunk as rc

    out = tmp_path / "rrd"
    result = runner.invoke(main, ["cosim", "run", "--out", str(out), "--stop", "0.3",
                                  "--sensor", "encoder"])
    assert result.exit_code == 0, result.output
    measured = _columns(out / "results.csv")["sensor.theta_measured"]
    logged = []
    for chunk in rc.RrdReader(out / "run.rrd").stream():
        batch = chunk.to_record_batch()
        if chunk.entity_path == "/sensor/theta_measured" and \
                "Scalars:scalars" in batch.schema.names:
            logged += [v[0] for v in batch.column("Scalars:scalars").to_pylist()]
    np.testing.assert_array_equal(np.array(logged), measured)
