"""Export for other FMI tools: reference runs (FMI cross-check layout), SSP, host set-up."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from flexlink.fmus.build import FMU_SPECS
from flexlink.orchestrator.master import CoSimulation
from flexlink.orchestrator.system import TIME_STAMP_INPUTS, drop_time_stamps, preset

from flexlink.export import (
    read_reference_run,
    rerun_reference,
    write_reference_run,
)


@pytest.fixture(scope="module")
def reference_dir(all_fmus, tmp_path_factory):
    """The four reference runs over each FMU's DefaultExperiment (1 ms, 5 s)."""
    out = tmp_path_factory.mktemp("reference-runs")
    recordings: dict = {}
    for key, path in all_fmus.items():
        write_reference_run(key, path, out, loop_fmus=all_fmus, recordings=recordings)
    return out


@pytest.mark.parametrize("key", sorted(FMU_SPECS))
def test_reference_run_layout_and_rerun(reference_dir, all_fmus, descriptions, key):
    model = FMU_SPECS[key].model_identifier
    for suffix in ("_in.csv", "_ref.csv", "_ref.opt"):
        assert (reference_dir / f"{model}{suffix}").is_file()
    opt = (reference_dir / f"{model}_ref.opt").read_text().splitlines()
    assert [line.split(",")[0] for line in opt] == ["StartTime", "StopTime", "StepSize", "RelTol"]
    run = read_reference_run(reference_dir, model)
    md = descriptions[key]
    assert run.input_names == [v.name for v in md.modelVariables if v.causality == "input"]
    assert run.output_names == [v.name for v in md.modelVariables if v.causality == "output"]
    experiment = md.defaultExperiment
    assert (run.start_time, run.stop_time, run.step_size) == (
        float(experiment.startTime), float(experiment.stopTime), float(experiment.stepSize))
    assert (run.stop_time, run.step_size) == (5.0, 1e-3)
    assert len(run.inputs) == len(run.reference) == 5001
    np.testing.assert_allclose(run.inputs["time"], np.arange(5001) * 1e-3, rtol=0, atol=1e-15)
    # the inputs exercise the FMU: something moves after the controller switches on; the
    # time stamps stay open (-1: the cross-check convention holds the inputs of t_k)
    stamps = [n for n in run.input_names if n in TIME_STAMP_INPUTS]
    assert all(np.ptp(run.inputs[n]) > 0 for n in run.input_names if n not in stamps)
    assert all(np.all(run.inputs[n] == (0.0 if n == "torque_lead" else -1.0)) for n in stamps)
    first = run.output_names[0]
    assert np.ptp(run.reference[first]) > 1e-3
    # A fresh instance reproduces its reference (deterministic: bit for bit here;
    # the tolerance a foreign tool gets is RelTol times the signal's peak).
    again = rerun_reference(all_fmus[key], run.inputs, run.step_size)
    for name in run.output_names:
        assert np.array_equal(again[name], run.reference[name]), name


@pytest.mark.parametrize("key", sorted(FMU_SPECS))
def test_fmpy_simulate_fmu_reproduces_the_reference(reference_dir, all_fmus, key):
    """The cross-check hosts' convention: fmpy's own driver on `_in.csv` gives `_ref.csv`,
    every output, all 5 s, within RelTol x peak (measured: at most 4e-6 of that band,
    from fmpy's step sizes (k+1)h - kh); row 0 (after initialization) is identical."""
    from fmpy import simulate_fmu

    run = read_reference_run(reference_dir, FMU_SPECS[key].model_identifier)
    got = simulate_fmu(str(all_fmus[key]), start_time=run.start_time,
                       stop_time=run.stop_time, output_interval=run.step_size,
                       input=run.inputs, output=run.output_names)
    assert len(got) == len(run.reference)
    np.testing.assert_allclose(got["time"], run.reference["time"], rtol=0, atol=1e-12)
    for name in run.output_names:
        np.testing.assert_allclose(got[name], run.reference[name], rtol=0,
                                   atol=run.tolerance(name), err_msg=name)
        assert got[name][0] == run.reference[name][0], name


@pytest.mark.parametrize("key", ["csmc", "fsmc"])
def test_controller_reference_holds_the_input_over_the_step(reference_dir, descriptions, key):
    """Row k+1 of a controller's `_ref.csv` is read after doStep with u(t_k) held: its
    sliding variable s = thetadot + lambda (theta - theta_d) (eq. 9) is that of the
    `_in.csv` row k, not of row k+1; row 0 is that of row 0."""
    start = {v.name: float(v.start) for v in descriptions[key].modelVariables
             if v.causality == "parameter" and v.type == "Real"}
    run = read_reference_run(reference_dir, FMU_SPECS[key].model_identifier)
    u = run.inputs
    s = u["theta_dot"] + start["lambda"] * (u["theta"] - start["theta_d"])
    np.testing.assert_allclose(run.reference["s"][1:], s[:-1], rtol=0, atol=1e-12)
    assert run.reference["s"][0] == pytest.approx(s[0], abs=1e-12)
    assert np.abs(s[1:] - s[:-1]).max() > 1e-3  # one row apart is a visible difference


# ------------------------------------------------------------------- SSP
#: A loop that stays stable with the Jacobi delay (see the README): FSMC on true states,
#: two modes, 0.5 ms, 0.5 s.
SSP_STEP, SSP_STOP = 5e-4, 0.5


@pytest.fixture(scope="module")
def ssp_case(all_fmus, tmp_path_factory):
    from flexlink.export import simulate_jacobi, write_ssp

    spec = preset("fsmc", "true", 2, step=SSP_STEP, stop=SSP_STOP)
    ssp = write_ssp(spec, all_fmus, tmp_path_factory.mktemp("ssp") / "loop.ssp")
    return {
        "spec": spec, "ssp": ssp,
        "gauss_seidel": CoSimulation(spec, all_fmus).run(),
        "jacobi": simulate_jacobi(spec, all_fmus),
        "jacobi_zero_start": simulate_jacobi(spec, all_fmus, initial_exchange=False),
    }


def _assert_close(got, want, columns, rows, rel):
    for name in columns:
        a, b = got.column(name)[rows[0]], want.column(name)[rows[1]]
        np.testing.assert_allclose(a, b, rtol=0, atol=rel * max(1.0, np.abs(b).max()),
                                   err_msg=name)


def test_ssp_package_layout(ssp_case, all_fmus):
    import zipfile

    with zipfile.ZipFile(ssp_case["ssp"]) as zf:
        names = sorted(zf.namelist())
        ssd = zf.read("SystemStructure.ssd").decode()
    assert names == ["SystemStructure.ssd"] + sorted(
        f"resources/{FMU_SPECS[k].model_identifier}.fmu" for k in ("plant", "observer", "fsmc"))
    assert '<ssv:Integer value="2" />' in ssd  # the plant's n_modes binding
    assert 'baseStepSize="0.0005"' in ssd
    # no system-level connectors (libcosim rejects them)
    assert ssd.count("<ssd:Connectors>") == 3


def test_ssp_runs_in_fmpy(ssp_case):
    """fmpy's SSP master == flexlink's FMUs on a Jacobi schedule with zero initial inputs,
    to 1e-12 of each signal's peak (same FMUs, same calls in the same order)."""
    from flexlink.export import simulate_ssp_fmpy

    got = simulate_ssp_fmpy(ssp_case["ssp"], SSP_STEP, SSP_STOP)
    want = ssp_case["jacobi_zero_start"]
    assert len(got.time) == len(want.time) - 1
    np.testing.assert_allclose(got.time, want.time[1:], rtol=0, atol=1e-12)
    assert np.abs(got.column("controller.tau")).max() > 40.0
    _assert_close(got, want, want.columns, (slice(None), slice(1, None)), 1e-12)
    _assert_gauss_seidel_band(got, ssp_case["gauss_seidel"], (slice(None), slice(1, None)))


def _assert_gauss_seidel_band(got, gauss_seidel, rows):
    """Against flexlink's Gauss-Seidel run the one-step torque delay shows: the hub angle
    within 5e-3 rad (measured 2.6e-3), the tip within 2e-3 m (1.0e-3) over 0.5 s at 0.5 ms.
    Before the controller switches on (0.02 s) nothing differs."""
    for name, band in (("plant.theta", 5e-3), ("plant.tip_deflection", 2e-3)):
        diff = np.abs(got.column(name)[rows[0]] - gauss_seidel.column(name)[rows[1]])
        assert diff.max() < band, (name, diff.max())
        assert diff.max() > 1e-2 * band  # the band is not vacuous: the delay is visible
    t = gauss_seidel.time[rows[1]]
    early = t <= 0.02
    np.testing.assert_allclose(got.column("plant.theta")[rows[0]][early],
                               gauss_seidel.column("plant.theta")[rows[1]][early], atol=1e-12)


def test_ssp_runs_in_libcosim(ssp_case):
    """libcosim's parallel master == flexlink's FMUs on a Jacobi schedule (with libcosim's
    initial value iterations), to 1e-9 of each signal's peak; measured 2e-12 (libcosim
    counts time in integer nanoseconds). Row 0 is skipped: libcosim's last-value
    observer has nothing before the first step."""
    pytest.importorskip("libcosimpy")
    from flexlink.export import simulate_ssp_libcosim

    got = simulate_ssp_libcosim(ssp_case["ssp"], SSP_STEP, SSP_STOP)
    want = ssp_case["jacobi"]
    assert sorted(got.columns) == sorted(want.columns)
    np.testing.assert_allclose(got.time, want.time, rtol=0, atol=1e-12)
    _assert_close(got, want, want.columns, (slice(1, None), slice(1, None)), 1e-9)
    _assert_gauss_seidel_band(got, ssp_case["gauss_seidel"], (slice(1, None), slice(1, None)))


_LIBCOSIM_HOST = r"""
#include <dlfcn.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef struct cosim_execution_s cosim_execution;
typedef struct cosim_observer_s cosim_observer;
typedef struct { char name[1024]; int index; } cosim_slave_info;
cosim_execution* cosim_ssp_fixed_step_execution_create(const char*, bool, int64_t, int64_t);
cosim_observer* cosim_last_value_observer_create(void);
int cosim_execution_add_observer(cosim_execution*, cosim_observer*);
int cosim_execution_step(cosim_execution*, int64_t);
int cosim_execution_get_num_slaves(cosim_execution*);
int cosim_execution_get_slave_infos(cosim_execution*, cosim_slave_info*, size_t);
int cosim_observer_slave_get_real(cosim_observer*, int, const uint32_t*, size_t, double*);
const char* cosim_last_error_message(void);

/* host SSP STEP_NS STEPS SLAVE VR: that slave's output after each step */
int main(int argc, char** argv) {
    printf("python before %d\n", dlsym(RTLD_DEFAULT, "Py_IsInitialized") != NULL);
    cosim_execution* e = cosim_ssp_fixed_step_execution_create(argv[1], false, 0,
                                                               atoll(argv[2]));
    if (!e) { printf("failed: %s\n", cosim_last_error_message()); return 1; }
    cosim_observer* o = cosim_last_value_observer_create();
    cosim_execution_add_observer(e, o);
    cosim_slave_info infos[16];
    int n = cosim_execution_get_num_slaves(e), slave = -1;
    cosim_execution_get_slave_infos(e, infos, (size_t)n);
    for (int i = 0; i < n; i++) if (!strcmp(infos[i].name, argv[4])) slave = infos[i].index;
    uint32_t vr = (uint32_t)atoi(argv[5]);
    for (long k = 0; k < atol(argv[3]); k++) {
        double y;
        if (cosim_execution_step(e, 1) || cosim_observer_slave_get_real(o, slave, &vr, 1, &y)) {
            printf("failed: %s\n", cosim_last_error_message());
            return 1;
        }
        printf("y %.17g\n", y);
    }
    printf("python after %d\n", dlsym(RTLD_DEFAULT, "Py_IsInitialized") != NULL);
    return 0;
}
"""


@pytest.mark.skipif(shutil.which("cc") is None, reason="needs a C compiler")
def test_libcosim_in_a_c_program_runs_the_ssp_with_no_environment_lines(ssp_case, all_fmus,
                                                                        tmp_path):
    """libcosim's C library, linked into a C program started with no LD_PRELOAD and no
    PYTHONPATH (no Python in the process until the FMUs load it), runs the SSP exactly as
    libcosim through libcosimpy in this Python process."""
    libcosimpy = pytest.importorskip("libcosimpy")
    import fmpy

    from flexlink.export import simulate_ssp_libcosim

    lib = Path(libcosimpy.__file__).parent / "libcosimc"
    (tmp_path / "host.c").write_text(_LIBCOSIM_HOST)
    subprocess.run(["cc", "-O1", "-o", str(tmp_path / "host"), str(tmp_path / "host.c"),
                    f"-L{lib}", "-lcosimc", f"-Wl,-rpath,{lib}", "-ldl"],
                   check=True, capture_output=True)
    theta = {v.name: v.valueReference for v in fmpy.read_model_description(
        str(all_fmus["plant"])).modelVariables}["theta"]
    steps = int(round(SSP_STOP / SSP_STEP))
    env = {k: v for k, v in os.environ.items()
           if k not in ("LD_PRELOAD", "PYTHONPATH", "FLEXLINK_LIBPYTHON")}
    proc = subprocess.run([str(tmp_path / "host"), str(ssp_case["ssp"]),
                           str(int(round(SSP_STEP * 1e9))), str(steps), "plant", str(theta)],
                          env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    lines = [x for x in proc.stdout.splitlines() if x.startswith(("python ", "y "))]
    assert (lines[0], lines[-1]) == ("python before 0", "python after 1")
    got = np.array([float(x.removeprefix("y ")) for x in lines[1:-1]])
    want = simulate_ssp_libcosim(ssp_case["ssp"], SSP_STEP, SSP_STOP).column("plant.theta")
    assert len(got) == steps == len(want) - 1
    assert np.abs(want).max() > 0.1  # the hub turns
    np.testing.assert_array_equal(got, want[1:])


def test_jacobi_delay_destabilises_the_loop_at_1ms_unless_the_stamps_show_it(all_fmus):
    """At 1 ms the torque delay of a parallel master makes the FSMC loop diverge when the
    FMUs cannot see it (no time stamps: measured peak torque 4.4 kN m against 67 N m);
    with the stamps the controller predicts over it and the peak is the Gauss-Seidel
    loop's within 10 % (measured 64.0 against 66.8 N m)."""
    from flexlink.export import simulate_jacobi

    spec = preset("fsmc", "true", 2, step=1e-3, stop=0.5)
    gauss_seidel = CoSimulation(spec, all_fmus).run()
    blind = simulate_jacobi(drop_time_stamps(preset("fsmc", "true", 2, step=1e-3, stop=0.5)),
                            all_fmus)
    stamped = simulate_jacobi(spec, all_fmus)
    peak_gs = np.abs(gauss_seidel.column("controller.tau")).max()
    assert peak_gs < 100.0
    assert np.abs(blind.column("controller.tau")).max() > 10 * peak_gs
    assert np.abs(stamped.column("controller.tau")).max() == pytest.approx(peak_gs, rel=0.10)


# ------------------------------------------------------------------- CLI
def test_cli_export_writes_the_bundle(all_fmus, tmp_path, monkeypatch):
    import flexlink.fmus.build as build
    from click.testing import CliRunner

    from flexlink.cli import main
    from flexlink.export import read_reference_run

    monkeypatch.setattr(build, "cached_fmu", lambda key, cache_dir=None: all_fmus[key])
    out = tmp_path / "bundle"
    result = CliRunner().invoke(main, ["export", str(out), "--states", "true",
                                       "--master", "gauss-seidel", "--step", "5e-4",
                                       "--stop", "0.2"])
    assert result.exit_code == 0, result.output
    for key in FMU_SPECS:
        model = FMU_SPECS[key].model_identifier
        assert (out / f"{model}.fmu").read_bytes() == all_fmus[key].read_bytes()
        # the references cover the DefaultExperiment: 5 s at 1 ms
        assert len(read_reference_run(out, model).reference) == 5001
    assert (out / "flexlink.ssp").is_file()
    readme = (out / "README.md").read_text()
    assert "FLEXLINK_LIBPYTHON=" in readme and "PYTHONPATH=" in readme and "Jacobi" in readme
    assert "LD_PRELOAD" not in readme  # the FMUs load libpython themselves


def test_every_component_binding_and_connection_is_in_the_ssd(all_fmus):
    """Parameters set on each instance (every type) are bound on that component, with
    their value; every connection is written (not only the plant's n_modes)."""
    from xml.etree.ElementTree import fromstring

    from flexlink.orchestrator.system import apply_parameter

    from flexlink.export import ssd_xml

    spec = preset("fsmc", "observer", 1, step=5e-4, stop=0.5)
    values = {("plant", "payload_mass"): 2.5, ("plant", "centrifugal_stiffening"): False,
              ("observer", "kind"): "luenberger", ("observer", "flex_pole_re"): -180.0,
              ("controller", "theta_d"): 1.2, ("controller", "v2_window"): 2}
    for (inst, name), value in values.items():
        apply_parameter(spec, inst, name, value)
    root = fromstring(ssd_xml(spec, all_fmus))
    ns = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
          "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues"}
    bound = {}
    for comp in root.iterfind(".//ssd:Component", ns):
        for param in comp.iterfind(".//ssv:Parameter", ns):
            (typed,) = list(param)
            bound[comp.get("name"), param.get("name")] = (typed.tag.split("}")[1],
                                                          typed.get("value"))
    assert bound == {
        ("plant", "n_modes"): ("Integer", "1"), ("plant", "payload_mass"): ("Real", "2.5"),
        ("plant", "centrifugal_stiffening"): ("Boolean", "false"),
        ("observer", "kind"): ("String", "luenberger"),
        ("observer", "flex_pole_re"): ("Real", "-180.0"),
        ("controller", "theta_d"): ("Real", "1.2"), ("controller", "v2_window"): ("Integer", "2"),
    }
    written = {(c.get("startElement"), c.get("startConnector"), c.get("endElement"),
                c.get("endConnector")) for c in root.iterfind(".//ssd:Connection", ns)}
    assert written == {(c.source_instance, c.source_variable, c.target_instance,
                        c.target_variable) for c in spec.connections}


def test_an_ssp_with_the_encoder_runs_in_fmpy_as_on_flexlinks_jacobi_schedule(all_fmus,
                                                                             tmp_path):
    """``--sensor encoder``: the encoder is a component between plant and observer, and
    fmpy's SSP master runs it as flexlink's Jacobi schedule does, bit for bit (the
    quantised hub angle included)."""
    import zipfile

    from flexlink.export import simulate_jacobi, simulate_ssp_fmpy, write_ssp

    spec = preset("fsmc", "true", 2, step=SSP_STEP, stop=0.25, sensor="encoder")
    spec.instances["sensor"].parameters.update(counts_per_revolution=1024, noise_std=1e-4)
    ssp = write_ssp(spec, all_fmus, tmp_path / "encoder.ssp")
    with zipfile.ZipFile(ssp) as zf:
        ssd = zf.read("SystemStructure.ssd").decode()
        assert "resources/FlexlinkEncoder.fmu" in zf.namelist()
    assert 'name="sensor"' in ssd and '<ssv:Integer value="1024" />' in ssd
    assert ('startElement="sensor" startConnector="theta_measured" endElement="observer" '
            'endConnector="theta"') in ssd
    got = simulate_ssp_fmpy(ssp, SSP_STEP, 0.25)
    want = simulate_jacobi(spec, all_fmus, initial_exchange=False)
    measured = got.column("sensor.theta_measured")
    assert np.ptp(measured) > 5 * 2 * np.pi / 1024  # the link moved by counts
    # the time stamps are each master's own sum of steps (equal to rounding), the rest bit
    # for bit
    stamps = [c for c in want.columns
              if c.endswith(("sample_time", "estimate_time", "measured_time", "tau_time"))]
    _assert_close(got, want, [c for c in want.columns if c not in stamps],
                  (slice(None), slice(1, None)), 0.0)
    _assert_close(got, want, stamps, (slice(None), slice(1, None)), 1e-12)


def test_a_reference_for_a_non_default_stop_reads_back_as_written(all_fmus, tmp_path):
    """A process that writes several references (export, the paper) in a row: the second,
    for another stop, is read back with its own length and options."""
    for stop, rows in ((0.3, 301), (0.05, 51)):
        out = tmp_path / f"stop-{stop}"
        write_reference_run("plant", all_fmus["plant"], out, stop=stop)
        run = read_reference_run(out, "FlexlinkPlant")
        assert len(run.reference) == rows
        assert run.reference[-1][0] == pytest.approx(stop)
        assert f"StopTime,  {stop}" in (out / "FlexlinkPlant_ref.opt").read_text()
