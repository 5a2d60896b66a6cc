"""The controller FMUs through fmpy against a separate transcription of the paper's laws.

``tests/independent/control.py`` writes eq. 10, 12-22 and 23-27 and both Mamdani systems
again without flexlink. Each parameter is changed alone from its default; the FMU must
follow the transcription with that change, and the change must show in the outputs (a
parameter the FMU ignored would leave them at the default run's values).

Convention (the master's, Gauss-Seidel): at each ``t_k`` set the four states of ``t_k``,
read the outputs of ``t_k``, then ``doStep(t_k, h)``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from flexlink.fmus.build import cached_fmu

from ...independent import control as paper
from ..helpers import instance

H = 1e-3
STEPS = 500
STATES = ("theta", "q1", "theta_dot", "q1_dot")
OUTPUTS = {"csmc": ("tau", "s", "phi"), "fsmc": ("tau", "s", "phi", "eta", "alpha", "w")}
MODEL = {"csmc": "FlexlinkCsmc", "fsmc": "FlexlinkFsmc"}
DEFAULT_F3 = {"csmc": 12.5, "fsmc": 7.5}


def trajectory(t: float, theta_d: float = math.pi / 2) -> tuple[float, float, float, float]:
    """A smooth rise to the set-point with a decaying vibration (not a closed loop): s goes
    from -lambda theta_d to about 0, so s_n sweeps [0, 1] and the boundary layer is met."""
    tc = 0.06
    theta = theta_d * (1.0 - (1.0 + t / tc) * math.exp(-t / tc))
    theta_dot = theta_d * t / tc**2 * math.exp(-t / tc)
    w, decay = 2 * math.pi * 7.0, 0.5
    q = 0.002 * math.sin(w * t) * math.exp(-t / decay)
    q_dot = 0.002 * math.exp(-t / decay) * (w * math.cos(w * t) - math.sin(w * t) / decay)
    return theta, q, theta_dot, q_dot


def run_fmu(fmu, kind: str, steps: int, target: float = math.pi / 2, **params) -> np.ndarray:
    """Outputs at each ``t_k`` for the states of :func:`trajectory` towards ``target``."""
    rows = []
    with instance(fmu, kind, **params) as ctrl:
        for k in range(steps):
            ctrl.set(**dict(zip(STATES, trajectory(k * H, target), strict=True)))
            rows.append(ctrl.get(*OUTPUTS[kind]))
            ctrl.slave.doStep(k * H, H)
    return np.array(rows)


def run_paper(kind: str, steps: int, theta_d: float = math.pi / 2, **kwargs) -> np.ndarray:
    law = paper.PaperController(fuzzy=kind == "fsmc", theta_d=theta_d,
                                **{"F3": DEFAULT_F3[kind], **kwargs})
    rows = []
    for k in range(steps):
        x = trajectory(k * H, theta_d)
        out = law.outputs(k * H, x)
        rows.append([out[n] for n in OUTPUTS[kind]])
        law.advance(k * H, H, x)
    return np.array(rows)


@pytest.fixture(scope="module")
def fmus(fmu_cache):
    return {kind: cached_fmu(kind, fmu_cache) for kind in ("csmc", "fsmc")}


@pytest.fixture(scope="module")
def default_runs(fmus):
    return {kind: run_fmu(fmus[kind], kind, STEPS) for kind in fmus}


def _compare(got: np.ndarray, want: np.ndarray, kind: str) -> None:
    for i, name in enumerate(OUTPUTS[kind]):
        scale = max(1.0, float(np.abs(want[:, i]).max()))
        np.testing.assert_allclose(got[:, i], want[:, i], rtol=0, atol=1e-9 * scale,
                                   err_msg=f"{kind}.{name}")


@pytest.mark.covers("FlexlinkCsmc.tau", "FlexlinkCsmc.s", "FlexlinkCsmc.phi",
                    "FlexlinkFsmc.tau", "FlexlinkFsmc.s", "FlexlinkFsmc.phi",
                    "FlexlinkFsmc.eta", "FlexlinkFsmc.alpha")
@pytest.mark.parametrize("kind", ["csmc", "fsmc"])
def test_defaults_follow_the_paper(default_runs, kind):
    want = run_paper(kind, STEPS)
    _compare(default_runs[kind], want, kind)
    tau = default_runs[kind][:, 0]
    assert np.all(tau[:20] == 0.0) and np.all(tau[20:] != 0.0)  # t_on = 0.02 s
    # the run covers the reaching phase and the boundary layer
    s, phi = default_runs[kind][:, 1], default_runs[kind][:, 2]
    assert (np.abs(s) > phi).any() and (np.abs(s) < phi).any()


#: (parameter, value, keyword of PaperController) for the sampled-data laws
LAW_CASES = [("theta_d", 1.0, "theta_d"), ("lambda", 25.0, "lam"), ("F3", 4.0, "F3"),
             ("t_on", 0.05, "t_on")]
CASES = [(kind, *case) for kind in ("csmc", "fsmc") for case in LAW_CASES] + [
    ("csmc", "eta", 20.0, "eta")]


@pytest.mark.parametrize(("kind", "name", "value", "keyword"), [
    pytest.param(*c, marks=pytest.mark.covers(f"{MODEL[c[0]]}.{c[1]}={c[2]!r}"),
                 id=f"{c[0]}-{c[1]}") for c in CASES])
def test_each_law_parameter_follows_the_paper(fmus, default_runs, kind, name, value, keyword):
    theta_d = value if name == "theta_d" else math.pi / 2
    got = run_fmu(fmus[kind], kind, STEPS, target=theta_d, **{name: value})
    want = run_paper(kind, STEPS, **{"theta_d": theta_d, keyword: value})
    _compare(got, want, kind)
    if name == "theta_d":
        return  # another trajectory: nothing to compare with the default run
    assert np.abs(got[:, 0] - default_runs[kind][:, 0]).max() > 1e-3  # the torque changed
    if name == "t_on":
        tau = got[:, 0]
        assert np.all(tau[:50] == 0.0) and np.all(tau[50:] != 0.0)


#: The robust design's terms, each alone, then the whole robust law (flexlink.designs).
ROBUST_CASES = [("coupling_scale", 0.518), ("modal_damping", 385.0), ("hub_damping", 586.7),
                ("approach_time", 0.3)]


@pytest.mark.parametrize(("kind", "name", "value"), [
    pytest.param(k, n, v, marks=pytest.mark.covers(f"{MODEL[k]}.{n}={v!r}"), id=f"{k}-{n}")
    for k in ("csmc", "fsmc") for n, v in ROBUST_CASES])
def test_each_robust_term_follows_the_transcription(fmus, default_runs, kind, name, value):
    got = run_fmu(fmus[kind], kind, STEPS, **{name: value})
    want = run_paper(kind, STEPS, **{name: value})
    _compare(got, want, kind)
    assert np.abs(got[:, 0] - default_runs[kind][:, 0]).max() > 1e-3  # the torque changed


@pytest.mark.parametrize("kind", [
    pytest.param(k, marks=pytest.mark.covers(f"{MODEL[k]}.rigid_feedforward=0.8"), id=k)
    for k in ("csmc", "fsmc")])
def test_the_robust_law_follows_the_transcription(fmus, kind):
    """The robust design's law (its rigid feedforward needs the approach reference)."""
    from flexlink.designs import DESIGNS

    law = dict(DESIGNS["robust"].parameters[kind])
    lam = law.pop("lambda")
    got = run_fmu(fmus[kind], kind, STEPS, **{"lambda": lam, **law})
    want = run_paper(kind, STEPS, lam=lam, **law)
    _compare(got, want, kind)
    without = run_fmu(fmus[kind], kind, STEPS, **{"lambda": lam, **law, "rigid_feedforward": 0.0})
    assert np.abs(got[:, 0] - without[:, 0]).max() > 1e-3


# ------------------------------------------------------------------ fuzzy systems
#: FIS parameters, each moved to a value that keeps the sets valid
FIS_CASES = {
    "eta_c0": -0.9, "eta_c1": -0.6, "eta_c2": 0.1, "eta_c3": 0.7, "eta_c4": 1.1,
    "eta_small_a": 0.0, "eta_small_b": 1.0, "eta_small_c": 6.0,
    "eta_large_a": 35.0, "eta_large_b": 41.5, "eta_large_c": 48.0,
    "alpha_c0": -1.2, "alpha_c1": -0.3, "alpha_c2": 0.1, "alpha_c3": 0.6, "alpha_c4": 0.9,
    "alpha_zero_a": -5.0, "alpha_zero_b": 1.0, "alpha_zero_c": 4.0,
    "alpha_large_a": -60.0, "alpha_large_b": -40.0, "alpha_large_c": -10.0,
}
PROBES = np.linspace(-1.3, 1.3, 105)


def _fis_args(prefix: str, changes: dict) -> tuple:
    if prefix == "eta":
        sets = {"small": paper.ETA_SMALL, "large": paper.ETA_LARGE}
        centres, order = paper.ETA_CENTRES, ("small", "large")
    else:
        sets = {"zero": paper.ALPHA_ZERO, "large": paper.ALPHA_LARGE}
        centres, order = paper.ALPHA_CENTRES, ("zero", "large")
    centres = tuple(changes.get(f"{prefix}_c{i}", c) for i, c in enumerate(centres))
    tris = [tuple(changes.get(f"{prefix}_{n}_{corner}", v)
                  for corner, v in zip("abc", sets[n], strict=True)) for n in order]
    return (centres, *tris)


def _fsmc_fis_outputs(fmu, params: dict) -> tuple[np.ndarray, np.ndarray]:
    """eta at e_n = PROBES (through theta) and alpha at s_n = PROBES (through theta_dot)."""
    theta_d, lam = math.pi / 2, 40.0
    etas, alphas = [], []
    with instance(fmu, "fis", **params) as ctrl:
        ctrl.set(theta=0.0, q1=0.0, theta_dot=0.0, q1_dot=0.0)
        ctrl.slave.doStep(0.0, H)  # latches s0 = -lambda theta_d
        s0 = -lam * theta_d
        for e_n in PROBES:
            ctrl.set(theta=theta_d * (1.0 - e_n), theta_dot=0.0)
            etas.append(ctrl.get("eta")[0])
        theta = 0.3
        for s_n in PROBES:
            ctrl.set(theta=theta, theta_dot=s0 * (1.0 - s_n) - lam * (theta - theta_d))
            alphas.append(ctrl.get("alpha")[0])
    return np.array(etas), np.array(alphas)


@pytest.fixture(scope="module")
def default_fis(fmus):
    return _fsmc_fis_outputs(fmus["fsmc"], {})


@pytest.mark.parametrize(("name", "value"), [
    pytest.param(n, v, marks=pytest.mark.covers(f"FlexlinkFsmc.{n}={v!r}"), id=n)
    for n, v in FIS_CASES.items()])
def test_each_fuzzy_parameter_follows_a_separate_mamdani(fmus, default_fis, name, value):
    etas, alphas = _fsmc_fis_outputs(fmus["fsmc"], {name: value})
    changes = {name: value}
    want_eta = [paper.eta_fis(x, *_fis_args("eta", changes)) for x in PROBES]
    want_alpha = [paper.alpha_fis(x, *_fis_args("alpha", changes)) for x in PROBES]
    np.testing.assert_allclose(etas, want_eta, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(alphas, want_alpha, rtol=1e-12, atol=1e-12)
    moved = etas if name.startswith("eta") else alphas
    default = default_fis[0] if name.startswith("eta") else default_fis[1]
    assert np.abs(moved - default).max() > 1e-3  # the parameter is used


# ------------------------------------------------------------------------ V2
@pytest.mark.covers("FlexlinkFsmc.v2_enabled=true", "FlexlinkFsmc.v2_window=2",
                    "FlexlinkFsmc.w")
@pytest.mark.parametrize("window", [1, 2])
def test_v2_law_follows_eq_23_to_27(fmus, default_runs, window):
    """Inside its activation window the torque uses kbar of eq. 25 with w' of eq. 27 (both
    as equalities) and w integrates w' (Euler); outside, the V1 law."""
    got = run_fmu(fmus["fsmc"], "fsmc", STEPS, v2_enabled=True, v2_window=window)
    want = run_paper("fsmc", STEPS, v2=True, v2_window=window)
    _compare(got, want, "fsmc")
    w = got[:, 5]
    assert np.abs(w).max() > 1e-3  # w moved: the window was active
    assert np.abs(got[:, 0] - default_runs["fsmc"][:, 0]).max() > 1.0
