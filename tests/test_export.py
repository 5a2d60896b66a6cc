"""Export for other FMI tools: reference runs (FMI cross-check layout), SSP, host set-up."""

from __future__ import annotations

import numpy as np
import pytest
from flexlink.fmus.build import FMU_SPECS
from flexlink.orchestrator.master import CoSimulation
from flexlink.orchestrator.system import preset

from flexlink.export import (
    read_reference_run,
    rerun_reference,
    write_reference_run,
)


@pytest.fixture(scope="module")
def reference_dir(all_fmus, tmp_path_factory):
    out = tmp_path_factory.mktemp("reference-runs")
    for key, path in all_fmus.items():
        write_reference_run(key, path, out, stop=0.5, loop_fmus=all_fmus)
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
    assert (run.start_time, run.stop_time, run.step_size) == (0.0, 0.5, 1e-3)
    assert len(run.inputs) == len(run.reference) == 501
    np.testing.assert_allclose(run.inputs["time"], np.arange(501) * 1e-3, rtol=0, atol=1e-15)
    # the inputs exercise the FMU: something moves after the controller switches on
    assert all(np.ptp(run.inputs[n]) > 0 for n in run.input_names)
    first = run.output_names[0]
    assert np.ptp(run.reference[first]) > 1e-3
    # A fresh instance reproduces its reference (deterministic: bit for bit here;
    # the tolerance a foreign tool gets is RelTol times the signal's peak).
    again = rerun_reference(all_fmus[key], run.inputs, run.step_size)
    for name in run.output_names:
        np.testing.assert_allclose(again[name], run.reference[name], rtol=0,
                                   atol=run.tolerance(name))
        assert np.array_equal(again[name], run.reference[name])


def test_controller_reference_equals_its_outputs_in_the_loop(reference_dir, all_fmus):
    """The standalone CSMC on recorded true states gives the loop's torque exactly:
    the ref's convention (outputs at t_k from inputs at t_k) is the Gauss-Seidel one."""
    run = read_reference_run(reference_dir, "FlexlinkCsmc")
    loop = CoSimulation(preset("csmc", "true", 2, stop=0.5), all_fmus).run()
    assert np.abs(loop.column("controller.tau")).max() > 50.0
    np.testing.assert_allclose(run.reference["tau"], loop.column("controller.tau"),
                               rtol=0, atol=1e-12)


def test_plant_reference_equals_fmpy_simulate_fmu(reference_dir, all_fmus):
    """fmpy's own driver on the _in.csv gives the plant's _ref.csv (no feedthrough, so
    fmpy's sampling before the input update does not matter for the plant)."""
    from fmpy import simulate_fmu

    run = read_reference_run(reference_dir, "FlexlinkPlant")
    got = simulate_fmu(str(all_fmus["plant"]), start_time=run.start_time,
                       stop_time=run.stop_time, output_interval=run.step_size,
                       input=run.inputs, output=run.output_names)
    assert len(got) == len(run.reference)
    for name in run.output_names:
        np.testing.assert_allclose(got[name], run.reference[name], rtol=0,
                                   atol=run.tolerance(name))
