"""The plant FMU through fmpy: validation, accuracy, bad input, several instances."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest
from flexlink.fmus.build import FMU_SPECS, build_fmu
from fmpy import simulate_fmu
from fmpy.validation import validate_fmu

from flexlink.physics import LinkModel, LinkParameters
from flexlink.profiles import paper_like_torque

from ..helpers import Instance, instance
from .test_integrator import reference_run


def test_validates_clean(plant_fmu):
    assert validate_fmu(str(plant_fmu)) == []


def test_model_description_declares_units_and_no_feedthrough(plant_fmu):
    from fmpy import read_model_description

    md = read_model_description(str(plant_fmu))
    by_name = {v.name: v for v in md.modelVariables}
    assert by_name["tau"].unit == "N.m" and by_name["theta"].unit == "rad"
    assert by_name["tip_deflection"].unit == "m"
    assert all(v.description for v in md.modelVariables)
    assert {u.name for u in md.unitDefinitions} >= {"rad", "m", "N.m", "kg", "Pa"}
    outputs = md.outputs
    assert len(outputs) == 12  # the ten signals, their time stamp and the torque's lead
    assert all(out.dependencies == [] for out in outputs)  # no direct feedthrough
    assert md.coSimulation.canBeInstantiatedOnlyOncePerProcess is False


def test_build_is_reproducible(plant_fmu, tmp_path):
    again = build_fmu(FMU_SPECS["plant"], tmp_path)
    assert again.read_bytes() == plant_fmu.read_bytes()
    with zipfile.ZipFile(again) as z:
        assert "binaries/linux64/FlexlinkPlant_pythonfmu.so" in z.namelist()


@pytest.mark.parametrize("modes", [1, 2])
def test_fmu_matches_monolithic_solve(plant_fmu, modes):
    h, steps = 1e-3, 2000
    torques = [paper_like_torque(k * h) for k in range(steps)]
    theta, tip = [], []
    with instance(plant_fmu, n_modes=modes) as plant:
        theta.append(plant.get("theta")[0])
        tip.append(plant.get("tip_deflection")[0])
        for k, tau in enumerate(torques):
            plant.set(tau=tau)
            plant.slave.doStep(k * h, h)
            th, w = plant.get("theta", "tip_deflection")
            theta.append(th)
            tip.append(w)
    model = LinkModel(LinkParameters(n_modes=modes))
    ref = reference_run(model, np.zeros(model.n_states), torques, h)
    n = model.n_coordinates
    assert np.abs(ref[:, 0]).max() > 0.3
    assert np.abs(np.array(theta) - ref[:, 0]).max() < 1e-7
    assert np.abs(np.array(tip) - ref[:, 1:n] @ model.tip_shape).max() < 1e-6


def test_fmpy_simulate_runs(plant_fmu):
    result = simulate_fmu(str(plant_fmu), stop_time=0.2, output_interval=1e-3,
                          start_values={"theta_dot_start": 1.0})
    assert result["theta"][-1] == pytest.approx(0.2, rel=0.05)


def test_initial_state_parameters_show_in_initialization(plant_fmu):
    plant = Instance(plant_fmu, "p")
    plant.slave.setupExperiment(startTime=0.0)
    plant.slave.enterInitializationMode()
    plant.set(theta_start=0.3, q1_start=0.001)
    theta, w = plant.get("theta", "tip_deflection")
    assert theta == 0.3 and w == pytest.approx(0.002, rel=1e-9)
    plant.slave.exitInitializationMode()
    plant.free()


def _error_messages(plant, call) -> list[str]:
    """The fmi2Error messages the FMU logged while ``call`` failed with fmi2Error."""
    from fmpy.fmi1 import FMICallException

    with pytest.raises(FMICallException) as err:
        call()
    assert err.value.status == 3  # fmi2Error, not fatal, not discard
    return [text for status, text in plant.messages if status == 3]


# The README promises a message naming the variable, the value and what is allowed; the
# guard prefixes the instance and the time. Exact messages: a substring such as "tau"
# would also be found in an instance name.
@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_torque_is_an_error(plant_fmu, value):
    with instance(plant_fmu, "p1") as plant:
        plant.set(tau=value)
        assert _error_messages(plant, lambda: plant.slave.doStep(0.0, 1e-3)) == [
            f"p1 at t = 0 s: input tau = {value!r}: must be finite"]
        assert all(np.isfinite(plant.get("theta", "tip_deflection")))


@pytest.mark.parametrize("step", [0.0, -1e-3, float("nan")])
def test_bad_step_is_an_error(plant_fmu, step):
    with instance(plant_fmu, "p2") as plant:
        assert _error_messages(plant, lambda: plant.slave.doStep(0.0, step)) == [
            f"p2 at t = 0 s: communication step size = {step!r}: must be finite and > 0"]


@pytest.mark.parametrize(
    ("name", "value", "message"),
    [("n_modes", 3, "n_modes = 3: must be in [1, 2]"),
     ("n_modes", 0, "n_modes = 0: must be in [1, 2]"),
     ("payload_mass", 0.0, "payload_mass = 0.0: must be > 0"),
     ("payload_mass", -2.0, "payload_mass = -2.0: must be > 0"),
     ("youngs_modulus", float("nan"),
      "youngs_modulus = nan: not finite; must be in [0, 1200000000000]"),
     ("youngs_modulus", -1.0, "youngs_modulus = -1.0: must be > 0")],
)
def test_bad_parameter_is_an_error(plant_fmu, name, value, message):
    plant = Instance(plant_fmu, "p3")
    plant.slave.setupExperiment(startTime=0.0)
    plant.slave.enterInitializationMode()
    plant.set(**{name: value})
    assert _error_messages(plant, plant.slave.exitInitializationMode) == [
        f"p3 at t = 0 s: 1 invalid parameter(s): {message}"]
    plant.slave.freeInstance()


def test_every_bad_parameter_is_reported_at_once(plant_fmu):
    plant = Instance(plant_fmu, "p4")
    plant.slave.setupExperiment(startTime=0.0)
    plant.slave.enterInitializationMode()
    plant.set(n_modes=3, payload_mass=-2.0)
    assert _error_messages(plant, plant.slave.exitInitializationMode) == [
        "p4 at t = 0 s: 2 invalid parameter(s): n_modes = 3: must be in [1, 2]; "
        "payload_mass = -2.0: must be > 0"]
    plant.slave.freeInstance()


def test_fixed_parameter_cannot_change_after_initialization(plant_fmu):
    with instance(plant_fmu, "p5") as plant:
        assert _error_messages(plant, lambda: plant.set(payload_mass=2.0)) == [
            "p5 at t = 0 s: parameter payload_mass is fixed after initialization "
            "(tried to set 2.0)"]


def test_two_instances_are_independent(plant_fmu):
    with instance(plant_fmu, "a", n_modes=2) as a, instance(plant_fmu, "b", n_modes=1) as b:
        for k in range(100):
            a.set(tau=50.0)
            b.set(tau=-50.0)
            a.slave.doStep(k * 1e-3, 1e-3)
            b.slave.doStep(k * 1e-3, 1e-3)
        theta_a = a.get("theta")[0]
        theta_b = b.get("theta")[0]
        q2_b = b.get("q2")[0]
    assert theta_a > 0 > theta_b
    assert q2_b == 0.0
    with instance(plant_fmu, "solo", n_modes=2) as solo:
        for k in range(100):
            solo.set(tau=50.0)
            solo.slave.doStep(k * 1e-3, 1e-3)
        assert solo.get("theta")[0] == theta_a


def test_cache_is_keyed_by_the_sources(fmu_cache, plant_fmu):
    from flexlink.fmus.build import cache_folder_name, cached_fmu

    spec = FMU_SPECS["plant"]
    assert plant_fmu.parent.name == cache_folder_name(spec.source_hash())
    # a source change means a new build
    assert cache_folder_name(spec.source_hash() + "0") != plant_fmu.parent.name
    before = plant_fmu.stat().st_mtime_ns
    assert cached_fmu("plant", fmu_cache) == plant_fmu  # built once, then reused
    assert plant_fmu.stat().st_mtime_ns == before
