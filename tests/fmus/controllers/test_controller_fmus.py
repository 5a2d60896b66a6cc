"""The controller FMUs through fmpy: validation, feedthrough, bad input, parameters."""

from __future__ import annotations

import math

import pytest
from flexlink.fmus.build import cached_fmu
from flexlink.fmus.controllers.sliding import SlidingModeCore, SmcParameters
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from ..helpers import Instance, instance

STATES = ("theta", "q1", "theta_dot", "q1_dot")


@pytest.fixture(scope="session", params=["csmc", "fsmc"])
def controller(request, fmu_cache):
    return request.param, cached_fmu(request.param, fmu_cache)


def test_validates_clean(controller):
    _, fmu = controller
    assert validate_fmu(str(fmu)) == []


def test_model_description_declares_feedthrough(controller):
    name, fmu = controller
    md = read_model_description(str(fmu))
    index = {v.name: v for v in md.modelVariables}
    deps = {out.variable.name: sorted(d.name for d in out.dependencies) for out in md.outputs}
    # the time stamp of the states decides the state the law is taken at
    assert deps["tau"] == sorted([*STATES, "state_time"])
    assert deps["s"] == ["state_time", "theta", "theta_dot"]
    assert deps["phi"] == [] and deps["tau_time"] == []
    if name == "fsmc":
        assert deps["eta"] == ["state_time", "theta"] and deps["w"] == []
        assert deps["alpha"] == ["state_time", "theta", "theta_dot"]
        assert index["F3"].start == "7.5" and index["v2_enabled"].start == "false"
    else:
        assert index["F3"].start == "12.5" and index["eta"].start == "11"
    assert index["tau"].unit == "N.m" and index["theta_d"].start == repr(math.pi / 2)
    assert index["predict_steps"].type == "Integer" and index["predict_steps"].start == "0"


def _outputs(inst, name):
    names = ["tau", "s", "phi"] + (["eta", "alpha", "w"] if name == "fsmc" else [])
    return dict(zip(names, inst.get(*names), strict=True))


def test_feedthrough_matches_behaviour(controller):
    """Setting an input changes only the outputs that declare it, at once, with no doStep.

    Two states: inside the boundary layer (the torque depends on theta there) and
    in the reaching phase with s_n between the alpha-FIS centres (alpha has a slope).
    Over both, every declared dependency on the states shows.
    """
    name, fmu = controller
    md = read_model_description(str(fmu))
    declared = {out.variable.name: {d.name for d in out.dependencies} for out in md.outputs}
    theta_d = math.pi / 2
    bases = [{"theta": theta_d - 0.01, "q1": 0.0004, "theta_dot": 0.45, "q1_dot": -0.02},
             {"theta": 1.2, "q1": 0.001, "theta_dot": 0.3, "q1_dot": -0.02}]
    seen = {out: set() for out in declared}
    with instance(fmu, "ft") as inst:
        for k in range(30):  # past t_on, so the torque is live
            inst.slave.doStep(k * 1e-3, 1e-3)
        for base in bases:
            for inp in STATES:
                inst.set(**base)
                before = _outputs(inst, name)
                inst.set(**{inp: base[inp] + 1e-3})
                after = _outputs(inst, name)
                for out in before:
                    if after[out] != before[out]:
                        assert inp in declared[out], (out, inp)
                        seen[out].add(inp)
        # unstamped (state_time < 0) the stamp changes nothing: declared for the stamped
        # law, which is made once per sample (a superset there, as with predict_steps)
        assert seen == {out: deps - {"state_time"} for out, deps in declared.items()}
        assert "torque_lead" not in set().union(*declared.values())  # a step's, not a sample's
        # The torque read at t_k is the core's, from the inputs set at t_k.
        x = tuple(bases[0].values())
        inst.set(**bases[0])
        tau = inst.get("tau")[0]
        if name == "csmc":
            core = SlidingModeCore(SmcParameters())
            for k in range(30):
                core.advance(k * 1e-3, 1e-3, (0.0, 0.0, 0.0, 0.0))
            assert tau == pytest.approx(core.evaluate(0.03, x).tau, rel=1e-12)
            assert tau != 0.0


@pytest.mark.covers("FlexlinkCsmc.predict_steps=1", "FlexlinkFsmc.predict_steps=1")
def test_predicting_controller_outputs_the_law_one_step_ahead(controller):
    """predict_steps = 1 through fmpy == the core with predict_steps = 1 driven alike;
    after the first doStep setting an input no longer changes the outputs."""
    name, fmu = controller
    core = (SlidingModeCore(SmcParameters(), predict_steps=1) if name == "csmc"
            else _fsmc_core(predict_steps=1))
    h = 1e-3
    x = [0.2, 1e-3, 0.6, -0.01]
    with instance(fmu, "pred", predict_steps=1) as inst:
        for k in range(40):
            t = k * h
            inst.set(**dict(zip(STATES, x, strict=True)))
            outputs = _outputs(inst, name)
            out = core.output(t, tuple(x))
            assert outputs["tau"] == pytest.approx(out.tau, rel=1e-12, abs=1e-12)
            if k > 0:
                inst.set(theta=x[0] + 0.1)  # a late input: the torque held stays
                assert _outputs(inst, name) == outputs
                inst.set(theta=x[0])
            inst.slave.doStep(t, h)
            core.advance(t, h, tuple(x), out)
            x = [v + 1e-3 * (i + 1) for i, v in enumerate(x)]
        assert abs(outputs["tau"]) > 1.0


def test_stamped_then_unstamped_predicting_controller_is_the_core_driven_alike(controller):
    """predict_steps = 1 with the states a step late by their stamp (a Jacobi master), past
    the switch-on, then the stamp left negative: every torque is the core's driven by hand,
    to the last bit. The stamped law is at the state brought a step forward with the torque
    held over it; once unstamped, at the core's own one-step prediction from the last
    stamped step (which the FMU makes only then). Without the lag correction, whose torque
    the core's law does not hold."""
    name, fmu = controller
    core = (SlidingModeCore(SmcParameters(), predict_steps=1) if name == "csmc"
            else _fsmc_core(predict_steps=1))
    h = 1e-3
    x = (0.2, 1e-3, 0.6, -0.01)
    tau_before = 0.0
    with instance(fmu, "switch", predict_steps=1, lag_correction=False) as inst:
        for k in range(45):
            t = k * h
            stamped = k < 35
            inst.set(**dict(zip(STATES, x, strict=True)),
                     state_time=(t - h if k else t) if stamped else -1.0)
            tau = inst.get("tau")[0]
            if stamped:
                law = core.state_after(x, [tau_before], h) if k else x
                out = core.evaluate(t, law)
            else:
                law, out = x, core.output(t, x)  # the law at core.predicted
            assert tau == out.tau, k
            inst.slave.doStep(t, h)
            core.advance(t, h, law, out)
            tau_before = tau
            x = tuple(v + 1e-3 * (i + 1) for i, v in enumerate(x))
        assert abs(tau) > 1.0


def _fsmc_core(predict_steps: int = 0) -> SlidingModeCore:
    from flexlink.fmus.controllers.fuzzy import default_alpha_fis, default_eta_fis

    return SlidingModeCore(SmcParameters(F3=7.5), eta_fis=default_eta_fis(),
                           alpha_fis=default_alpha_fis(), predict_steps=predict_steps)


def test_torque_is_zero_before_activation(controller):
    _, fmu = controller
    with instance(fmu, "off") as inst:
        for k in range(25):
            inst.set(theta=0.0, q1=0.0005, theta_dot=0.0, q1_dot=0.0)
            tau = inst.get("tau")[0]
            assert (tau == 0.0) == (k < 20), k
            inst.slave.doStep(k * 1e-3, 1e-3)


def _error_messages(inst, call) -> list[str]:
    from fmpy.fmi1 import FMICallException

    with pytest.raises(FMICallException) as err:
        call()
    assert err.value.status == 3  # fmi2Error
    return [text for status, text in inst.messages if status == 3]


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_input_is_an_error_and_never_a_nan_torque(controller, value):
    _, fmu = controller
    with instance(fmu, "c1") as inst:
        for k in range(25):
            inst.slave.doStep(k * 1e-3, 1e-3)
        good = inst.get("tau")[0]
        message = f"c1 at t = 0.025 s: input q1_dot = {value!r}: must be finite"
        assert _error_messages(inst, lambda: inst.set(q1_dot=value)) == [message]
        assert inst.get("tau")[0] == good
        assert _error_messages(inst, lambda: inst.slave.doStep(0.025, 1e-3)) == [
            message, "c1 at t = 0.025 s: fmi2DoStep is not allowed in state 'error': "
            "the instance failed earlier (restore an FMU state, reset or free it)"]
        assert inst.get("tau")[0] == good


@pytest.mark.parametrize(("param", "value", "message"), [
    ("theta_d", 0.0, "theta_d = 0.0: must not be 0: the normalised error e_n = "
                     "(theta_d - theta)/theta_d and the normalised s_n = (s0 - s)/s0 are "
                     "undefined for a zero set-point"),
    ("lambda", -1.0, "lambda = -1.0: must be > 0 (the sliding surface's slope)"),
    ("F3", float("nan"), "F3 = nan: not finite; must be >= 0"),
    ("t_on", float("inf"), "t_on = inf: not finite; must be >= 0"),
    ("predict_steps", 2, "predict_steps = 2: must be in [0, 1]")])
def test_bad_parameter_is_an_error(controller, param, value, message):
    _, fmu = controller
    inst = Instance(fmu, "c2")
    inst.slave.setupExperiment(startTime=0.0)
    inst.slave.enterInitializationMode()
    inst.set(**{param: value})
    assert _error_messages(inst, inst.slave.exitInitializationMode) == [
        f"c2 at t = 0 s: 1 invalid parameter(s): {message}"]
    inst.slave.freeInstance()


@pytest.mark.parametrize(("param", "value", "message"), [
    ("eta_c1", 2.0, "eta_c2 = 0.018: eta-FIS input centres (-0.98, 2.0, 0.018, 0.845, "
                    "0.997): must be strictly increasing (c2 is not above c1 = 2.0)"),
    ("eta_small_c", 50.0, "eta_small_c = 50.0: eta-FIS output sets (0.27, 0.27, 50.0) and "
                          "(40.59, 42.705, 42.705) overlap: the lower set must end where (or "
                          "before) the upper one starts"),
    ("v2_window", 3, "v2_window = 3: must be in [1, 2]")])
def test_bad_fuzzy_parameter_is_an_error(fmu_cache, param, value, message):
    inst = Instance(cached_fmu("fsmc", fmu_cache), "c3")
    inst.slave.setupExperiment(startTime=0.0)
    inst.slave.enterInitializationMode()
    inst.set(**{param: value})
    assert _error_messages(inst, inst.slave.exitInitializationMode) == [
        f"c3 at t = 0 s: 1 invalid parameter(s): {message}"]
    inst.slave.freeInstance()


def test_initial_outputs_from_parameters(fmu_cache):
    with instance(cached_fmu("csmc", fmu_cache), "init", eta=5.0, F3=3.0) as inst:
        s, phi = inst.get("s", "phi")
        assert phi == pytest.approx(8.0 / 40.0, rel=1e-14)
        assert s == pytest.approx(-40.0 * math.pi / 2, rel=1e-14)
