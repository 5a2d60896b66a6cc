"""The Rerun blueprint and beam picture, without a viewer (tests/orchestrator/test_rerun_viewer.py
checks them on the viewer's screenshot)."""

from __future__ import annotations

import re

import numpy as np
import pytest
import rerun.blueprint as rrb
from flexlink.orchestrator.rerun_sink import BEAM_VIEW_HALF_WIDTH, blueprint_for

ROLES = {"plant": "plant", "observer": "observer", "controller": "controller"}
PLANT = ["plant.theta", "plant.theta_dot", "plant.q1", "plant.q1_dot", "plant.tip_deflection"]
OBSERVER = ["observer.theta_hat", "observer.q1_hat", "observer.theta_dot_hat",
            "observer.q1_dot_hat"]
CSMC = ["controller.tau", "controller.s", "controller.phi"]
FSMC = [*CSMC, "controller.eta", "controller.alpha", "controller.w"]


def _views(part):
    if isinstance(part, rrb.Blueprint):
        part = part.root_container
    if hasattr(part, "class_identifier"):
        return [part]
    return [v for child in part.contents for v in _views(child)]


def _unit(name: str) -> str:
    found = re.findall(r"\[([^\]]+)\]", name)
    assert len(found) == 1, name
    return found[0]


def test_fsmc_layout_has_one_panel_per_signal_scale():
    views = _views(blueprint_for(ROLES, PLANT + OBSERVER + FSMC, 2.3, True))
    series = [v for v in views if v.class_identifier == "TimeSeries"]
    names = [v.name for v in series]
    for wanted in ("Hub angle theta and theta_d [rad]", "Tip deflection W(L,t) [mm]",
                   "Torque tau [N m]", "q21: actual and estimated [mm]",
                   "theta_dot: actual and estimated [rad/s]",
                   "q21_dot: actual and estimated [mm/s]", "Sliding variable s [rad/s]",
                   "Boundary layer Phi [rad/s]", "eta (fuzzy-tuned) [rad/s^2]",
                   "alpha (V2 law) [rad/s^2]", "theta estimation error [rad]",
                   "q21 estimation error [mm]",
                   # the observer's start-up transient, on panels of its own
                   "q21 estimate, start-up (t < 0.02 s) [mm]",
                   "theta_dot estimate, start-up (t < 0.02 s) [rad/s]"):
        assert wanted in names
    assert len(names) == len(set(names)) == 18
    # s, Phi, eta, alpha (and every other signal) have a panel of their own
    controller = [n for n in names if n.startswith(("Sliding", "Boundary", "eta (", "alpha ("))]
    assert len(controller) == 4
    for name in names:
        _unit(name)  # exactly one unit per panel


def test_csmc_layout_leaves_out_what_the_csmc_does_not_output():
    names = [v.name for v in _views(blueprint_for(ROLES, PLANT + OBSERVER + CSMC, 2.3, True))]
    assert not any(n.startswith(("eta (", "alpha (")) for n in names)
    assert len(names) == 17  # the beam, 2 hub-angle, tip, torque, 3 x 2 estimates, s, Phi,
    # 4 start-up estimates


def test_without_an_observer_there_are_no_estimate_panels():
    roles = {"plant": "arm", "controller": "smc"}
    columns = [c.replace("plant.", "arm.") for c in PLANT] + [c.replace("controller.", "smc.")
                                                              for c in CSMC]
    views = _views(blueprint_for(roles, columns, 2.3, False))
    names = [v.name for v in views]
    assert not any("estimat" in n for n in names)
    assert "q21 [mm]" in names and "Hub angle theta and theta_d [rad]" in names
    hub = next(v for v in views if v.name.startswith("Hub angle"))
    assert hub.contents == ["/arm/theta"]


def test_beam_view_is_framed_on_the_whole_reach():
    beam = next(v for v in _views(blueprint_for(ROLES, PLANT + CSMC, 2.3, True))
                if v.class_identifier == "2D")
    bounds = beam.properties["VisualBounds2D"]
    ranges = bounds.range.as_arrow_array().to_pylist()[0]
    half = BEAM_VIEW_HALF_WIDTH * 2.3
    assert np.allclose(ranges["x_range"], [-half, half])
    assert np.allclose(ranges["y_range"], [-half, half])
    assert half > 2.3 * np.hypot(1.0, 20 * 0.015)  # the link, bent 20 x 15 mm, fits


def test_blueprint_of_a_system_without_a_plant_still_opens():
    views = _views(blueprint_for({"controller": "c"}, ["c.tau"], None, False))
    assert [v.name for v in views] == ["Torque tau [N m]"]


def test_spawn_says_when_a_viewer_already_holds_its_port(monkeypatch):
    import socket
    import threading

    from flexlink.orchestrator.rerun_process import parse_rerun_mode, spawn_port
    from flexlink.orchestrator.rerun_sink import viewer_in_use

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(4)
    port = server.getsockname()[1]

    def answer():  # the server's half of an HTTP/2 handshake, as a viewer's gRPC server
        conn, _ = server.accept()
        conn.recv(1024)
        conn.sendall(bytes([0, 0, 0, 4, 0, 0, 0, 0, 0]))
        conn.close()

    thread = threading.Thread(target=answer, daemon=True)
    thread.start()
    assert viewer_in_use(port) == (f"a Rerun viewer already listens at 127.0.0.1:{port}: the "
                                   "run streams into it (set FLEXLINK_RERUN_PORT to start one "
                                   "of its own on another port)")
    thread.join(5)
    server.close()
    assert viewer_in_use(port) is None  # nobody listens now
    monkeypatch.setenv("FLEXLINK_RERUN_PORT", str(port))
    assert spawn_port() == port
    monkeypatch.setenv("FLEXLINK_RERUN_PORT", "98765")
    with pytest.raises(ValueError, match=r"FLEXLINK_RERUN_PORT='98765': must be a TCP port"):
        parse_rerun_mode("spawn")
