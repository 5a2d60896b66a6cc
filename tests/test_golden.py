"""Each FMU, run by fmpy from its committed ``<Model>_in.csv``, reproduces ``<Model>_ref.csv``.

The references in ``tests/golden/`` were computed once by ``tests/golden/make_golden.py``
from the independent transcriptions (``tests/independent/``), never by flexlink; see
``tests/golden/README.md``. Convention (FMI cross-check, ``fmpy.simulate_fmu``): inputs
of ``t_k`` set, ``doStep(t_k, h)``, outputs recorded as row ``t_(k+1)``; for the
controllers and the observer (direct feedthrough) row ``k+1`` therefore holds the outputs
of ``t_(k+1)`` computed from the inputs of ``t_k``, and the references were computed so.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fmpy import simulate_fmu

GOLDEN = Path(__file__).resolve().parent / "golden"
MODELS = {"plant": "FlexlinkPlant", "csmc": "FlexlinkCsmc", "fsmc": "FlexlinkFsmc",
          "observer": "FlexlinkObserver", "kalman_observer": "FlexlinkKalmanObserver",
          "encoder": "FlexlinkEncoder"}


def read_csv(path: Path) -> np.ndarray:
    with open(path) as fh:
        names = [n.strip().strip('"') for n in fh.readline().split(",")]
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    out = np.empty(len(data), dtype=[(n, np.float64) for n in names])
    for i, name in enumerate(names):
        out[name] = data[:, i]
    return out


def read_opt(path: Path) -> dict[str, float]:
    return {k.strip(): float(v) for k, v in
            (line.split(",") for line in path.read_text().splitlines() if line.strip())}


@pytest.fixture(scope="module")
def descriptions_by_model(descriptions):
    return {md.modelName: md for md in descriptions.values()}


@pytest.mark.parametrize("key", sorted(MODELS))
def test_golden_files_follow_the_cross_check_layout(key, descriptions_by_model):
    model = MODELS[key]
    md = descriptions_by_model[model]
    inputs = read_csv(GOLDEN / f"{model}_in.csv")
    ref = read_csv(GOLDEN / f"{model}_ref.csv")
    opt = read_opt(GOLDEN / f"{model}_ref.opt")
    assert list(opt) == ["StartTime", "StopTime", "StepSize", "RelTol"]
    assert list(inputs.dtype.names) == ["time"] + [v.name for v in md.modelVariables
                                                   if v.causality == "input"]
    assert list(ref.dtype.names) == ["time"] + [v.name for v in md.modelVariables
                                                if v.causality == "output"]
    n = round((opt["StopTime"] - opt["StartTime"]) / opt["StepSize"]) + 1
    assert len(inputs) == len(ref) == n
    np.testing.assert_allclose(ref["time"], opt["StartTime"] + np.arange(n) * opt["StepSize"],
                               rtol=0, atol=1e-12)


@pytest.mark.covers(*(f"{m}.{v}" for m, vs in {
    "FlexlinkPlant": ("theta", "q1", "q2", "theta_dot", "q1_dot", "q2_dot", "tip_deflection",
                      "tip_x", "tip_y", "energy"),
    "FlexlinkCsmc": ("tau", "s", "phi"),
    "FlexlinkFsmc": ("tau", "s", "phi", "eta", "alpha", "w"),
    "FlexlinkObserver": ("theta_hat", "q1_hat", "theta_dot_hat", "q1_dot_hat", "innovation"),
    "FlexlinkKalmanObserver": ("theta_hat", "q1_hat", "theta_dot_hat", "q1_dot_hat",
                               "innovation"),
    "FlexlinkEncoder": ("theta_measured",),
}.items() for v in vs))
@pytest.mark.parametrize("key", sorted(MODELS))
def test_fmu_reproduces_its_golden_reference(all_fmus, key):
    model = MODELS[key]
    inputs = read_csv(GOLDEN / f"{model}_in.csv")
    ref = read_csv(GOLDEN / f"{model}_ref.csv")
    opt = read_opt(GOLDEN / f"{model}_ref.opt")
    outputs = list(ref.dtype.names[1:])
    got = simulate_fmu(str(all_fmus[key]), start_time=opt["StartTime"],
                       stop_time=opt["StopTime"], output_interval=opt["StepSize"],
                       input=inputs, output=outputs)
    assert len(got) == len(ref)
    np.testing.assert_allclose(got["time"], ref["time"], rtol=0, atol=1e-12)
    for name in outputs:
        peak = float(np.abs(ref[name]).max())  # 0 for the FSMC's w (V2 off): exact zeros
        np.testing.assert_allclose(got[name], ref[name], rtol=0, atol=opt["RelTol"] * peak,
                                   err_msg=f"{model}.{name}")


@pytest.mark.parametrize("key", ["csmc", "fsmc", "observer"])
def test_the_convention_of_the_feedthrough_references_shows(all_fmus, key):
    """Read at the same instant as the inputs are set (flexlink's master), the outputs of
    a feedthrough FMU are one input ahead of the cross-check rows: far outside RelTol."""
    from flexlink.orchestrator.schedules import GaussSeidel

    from flexlink.export import rerun_reference

    model = MODELS[key]
    inputs = read_csv(GOLDEN / f"{model}_in.csv")
    ref = read_csv(GOLDEN / f"{model}_ref.csv")
    opt = read_opt(GOLDEN / f"{model}_ref.opt")
    first = ref.dtype.names[1]
    same = rerun_reference(all_fmus[key], inputs, opt["StepSize"], outputs=[first],
                           schedule=GaussSeidel())
    peak = float(np.abs(ref[first]).max())
    assert np.abs(same[first] - ref[first]).max() > 1e3 * opt["RelTol"] * peak
