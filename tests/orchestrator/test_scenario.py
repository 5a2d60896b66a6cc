"""The scenario options turned into a system: which option bound which parameter, and
how messages name the options (the command line's --step, Python's step=)."""

from __future__ import annotations

import math

import pytest
from flexlink.orchestrator.errors import ConfigError
from flexlink.orchestrator.parameter_sets import validated_set
from flexlink.orchestrator.scenario import ScenarioOptions, build_system
from flexlink.orchestrator.system import preset


def _bound(options: ScenarioOptions) -> dict[str, tuple[object, str]]:
    spec, found = build_system(options)
    assert found == []
    return {f"{b.instance}.{b.parameter}": (b.value, b.option) for b in spec.bindings}


def test_each_binding_names_the_option_as_the_command_line_spells_it():
    bound = _bound(ScenarioOptions(sensor="encoder", step=0.0005, master="gauss-seidel"))
    assert bound == {
        "observer.kind": ("kalman", "--sensor encoder"),
        "observer.communication_step": (0.0005, "--step 0.0005"),
        "observer.measurement_resolution": (2 * math.pi / 4096, "--sensor encoder"),
        "observer.measurement_noise_std": (0.0, "--sensor encoder"),
    }


def test_python_spelling_names_the_keyword_arguments():
    bound = _bound(ScenarioOptions(master="jacobi", design="paper", spelling="python"))
    jacobi = validated_set("jacobi", 1e-3).parameters
    assert bound == {
        "observer.communication_step": (1e-3, "the default step 0.001 s"),
        **{f"{role}.{k}": (v, "master='jacobi'") for role, values in jacobi.items()
           for k, v in values.items()},
        # the Kalman observer's model, told the controller on its estimates
        "controller.state_model_modes": (2, "master='jacobi'"),
    }


def test_a_config_systems_bindings_name_its_file_entries(tmp_path):
    config = tmp_path / "loop.toml"
    config.write_text(preset(sensor="encoder", step=0.002, stop=0.1).to_toml())
    bound = _bound(ScenarioOptions(config=config))
    assert bound["observer.communication_step"] == (0.002, "experiment.step = 0.002")
    assert bound["observer.kind"] == ("kalman", "the encoder instance 'sensor'")
    # --step over the file's experiment: the option is what bound it
    bound = _bound(ScenarioOptions(config=config, step=0.001))
    assert bound["observer.communication_step"] == (0.001, "--step 0.001")


def test_a_value_the_user_gave_is_not_a_binding():
    bound = _bound(ScenarioOptions(sensor="encoder", params=('observer.kind="luenberger"',)))
    assert "observer.kind" not in bound
    assert not any(option == "--sensor encoder" for _, option in bound.values())


@pytest.mark.parametrize(("spelling", "step", "theta_d", "params"), [
    ("cli", "--step -1.0", "--theta-d 0.0", "--param arm.mass"),
    ("python", "step = -1.0", "theta_d=0.0", "params arm.mass"),
])
def test_problems_name_the_options_in_the_callers_spelling(spelling, step, theta_d, params):
    options = ScenarioOptions(step=-1.0, theta_d=0.0, spelling=spelling)
    problems = options.problems()
    assert problems[0].startswith(f"{step}: must be")
    assert problems[1].startswith(f"{theta_d}: must be non-zero")
    with pytest.raises(ConfigError) as caught:
        _, found = build_system(ScenarioOptions(params=("arm.mass=1",), spelling=spelling))
        raise ConfigError(found)
    assert caught.value.problems[0].startswith(f"{params}: unknown instance 'arm'")
