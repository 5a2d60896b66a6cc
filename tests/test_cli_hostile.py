"""Hostile inputs: each is a clear exit 2 naming the option or file, in bounded time and
memory, never "failed unexpectedly" (exit 1) and never a traceback."""

from __future__ import annotations

import errno
import os
import re
import signal
import subprocess
import sys
import textwrap

import pytest
from click.testing import CliRunner
from flexlink.fmus.controllers.sliding import THETA_D_MAX
from flexlink.orchestrator.errors import ConfigError
from flexlink.orchestrator.system import MAX_TOML_BYTES, MAX_TOML_DEPTH
from flexlink.orchestrator.timegrid import MAX_POINTS

from flexlink.cli import main
from flexlink.compliance.static import MAX_DESCRIPTION_BYTES, read_description

FLEXLINK = [sys.executable, "-m", "flexlink"]


def _flexlink(fmu_cache, cwd, *args, stdout=subprocess.PIPE, timeout=120):
    return subprocess.run([*FLEXLINK, *args], stdout=stdout, stderr=subprocess.PIPE,
                          text=True, cwd=cwd, timeout=timeout,
                          env={**os.environ, "FLEXLINK_CACHE": str(fmu_cache)})


def _refused(result, *fragments):
    assert result.returncode == 2, result.stderr
    assert "failed unexpectedly" not in result.stderr and "Traceback" not in result.stderr
    for fragment in fragments:
        assert fragment in result.stderr, (fragment, result.stderr)


@pytest.mark.parametrize(("args", "fragments"), [
    (["--stop", "1e300"],
     ["--stop 1e+300 with step = 0.001", f"above the {MAX_POINTS:.0e} an experiment may have"]),
    (["--step", "1e-7", "--stop", "1e3"], ["1e+10 communication points"]),
    (["--theta-d", "1e308"], ["--theta-d 1e+308", f"within +-{THETA_D_MAX:.6g} rad"]),
    (["--param", "controller.theta_d=-1e308"],
     [f"controller.theta_d = -1e+308: must be in [{-THETA_D_MAX!r}, {THETA_D_MAX!r}]"]),
    (["--out", "x" * 300], ["the folder's name is 300 bytes long; at most"]),
    (["--param", "controller.F3=" + "[" * 50_000], ["controller.F3=<50000 characters>"]),
], ids=["stop-1e300", "ten-billion-points", "theta-d-1e308", "param-theta-d",
        "long-out-name", "deep-param"])
def test_an_unbounded_option_is_exit_2_naming_it(fmu_cache, tmp_path, args, fragments):
    result = _flexlink(fmu_cache, tmp_path, "cosim", "run", "--rerun", "off", *args)
    _refused(result, *fragments)
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_a_config_that_never_ends_is_refused_after_its_size_bound(fmu_cache, tmp_path):
    result = _flexlink(fmu_cache, tmp_path, "cosim", "run", "--config", "/dev/zero",
                       timeout=30)
    _refused(result, "--config '/dev/zero': is larger than", f"{MAX_TOML_BYTES // 1000:,} kB")


@pytest.mark.parametrize("command", [["cosim", "run"], ["sweep"]])
def test_a_toml_nested_past_its_depth_bound_is_exit_2(fmu_cache, tmp_path, command):
    (tmp_path / "deep.toml").write_text("a = " + "[" * 50_000 + "]" * 50_000 + "\n")
    (tmp_path / "nested.toml").write_text("a = " + "[" * (MAX_TOML_DEPTH + 1)
                                          + "]" * (MAX_TOML_DEPTH + 1) + "\n")
    for name in ("deep.toml", "nested.toml"):
        result = _flexlink(fmu_cache, tmp_path, *command, "--config", name)
        _refused(result, f"--config {name!r}: arrays or tables are nested more than "
                         f"{MAX_TOML_DEPTH} deep")


def test_many_bad_parameters_give_a_bounded_message_that_counts_them(fmu_cache, tmp_path):
    params = "\n".join(f"p{i} = {i}" for i in range(30_000))
    (tmp_path / "system.toml").write_text(textwrap.dedent("""\
        [experiment]
        step = 0.001
        stop = 0.01
        [instances.plant]
        fmu = "plant"
        [instances.plant.parameters]
        """) + params + "\n")
    result = _flexlink(fmu_cache, tmp_path, "cosim", "run", "--config", "system.toml")
    _refused(result, "plant.p0: not a parameter of plant")
    total = int(re.search(r"Error: (\d+) problems:", result.stderr).group(1))
    assert total > 30_000  # every unknown parameter counted (and what else is missing)
    assert f"  ... and {total - ConfigError.SHOWN} more" in result.stderr
    assert result.stderr.count("\n  - ") == ConfigError.SHOWN
    assert len(result.stderr) < 20_000


def test_option_and_parameter_problems_are_reported_together(fmu_cache, tmp_path):
    result = _flexlink(fmu_cache, tmp_path, "cosim", "run", "--step", "-1",
                       "--param", "observer.nope=1", "--param", "plant.zz=2",
                       "--param", "controller.lambda=-3")
    _refused(result, "4 problems:", "--step -1.0: must be a finite number > 0",
             "observer.nope: not a parameter of observer", "plant.zz: not a parameter of plant",
             "controller.lambda = -3")


def test_a_full_standard_output_is_exit_2_and_the_run_is_kept(fmu_cache, tmp_path):
    with open("/dev/full", "w") as full:
        result = _flexlink(fmu_cache, tmp_path, "cosim", "run", "--stop", "0.02", "--rerun",
                           "off", "--out", "run", stdout=full)
    _refused(result, "cannot write to standard output (No space left on device)")
    assert (tmp_path / "run" / "summary.json").is_file()


def test_a_sweep_axis_given_twice_is_exit_2(fmu_cache, tmp_path):
    result = _flexlink(fmu_cache, tmp_path, "sweep", "--grid", "controller.F3=7.5,10",
                       "--grid", "controller.F3=12.5", "--dry-run")
    _refused(result, "--grid 'controller.F3=12.5': the axis controller.F3 is given twice "
                     "(first as --grid 'controller.F3=7.5,10')")


def test_plot_of_a_binary_results_file_is_exit_2(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "results.csv").write_bytes(bytes(range(256)) * 100)
    result = CliRunner().invoke(main, ["plot", str(run)])
    assert result.exit_code == 2
    assert "results.csv: not a flexlink results file (not CSV text" in result.output


def test_a_huge_model_description_is_refused_unread(tmp_path):
    fmu = tmp_path / "huge"
    fmu.mkdir()
    with open(fmu / "modelDescription.xml", "wb") as fh:
        fh.write(b"<fmiModelDescription><!--")
        fh.truncate(MAX_DESCRIPTION_BYTES + 10)  # sparse: nothing is really written
    with pytest.raises(OSError) as err:
        read_description(fmu)
    assert err.value.errno == errno.EFBIG and "larger than 16 MB" in str(err.value)


def test_ctrl_c_before_the_commands_handlers_exits_130_without_a_traceback(tmp_path):
    """A signal while the command's modules still import: the entry module's first
    lines handle it (here the import is held open by a sleep)."""
    proc = subprocess.Popen([sys.executable, "-c",
                             "import time, flexlink.entry; print('imported', flush=True); "
                             "time.sleep(30)"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=tmp_path)
    assert proc.stdout.readline().strip() == "imported"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert err == "Aborted.\n"
