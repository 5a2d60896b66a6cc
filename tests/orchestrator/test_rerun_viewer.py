"""The Rerun recording as the viewer shows it: a headless viewer, a screenshot, measured.

The viewer (``rerun --headless``, rendering in software where there is no GPU,
e.g. Mesa's lavapipe) opens a run's ``run.rrd``; the test moves its time cursor
to 0.8 s (where the old, unframed beam view had lost the hub), reads the views'
own reports and takes screenshots of the whole viewer and of the beam view. On
the beam view it measures, from the colours of the picture, where the hub, the
payload, the reach circle and the set-point direction are, and compares them
with the run's results. Skipped, with the viewer's own words, where it cannot
start (no ``rerun`` executable, no graphics adapter).
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import shutil
import signal
import socket
import subprocess
import time

import numpy as np
import pytest
from click.testing import CliRunner
from flexlink.orchestrator.rerun_sink import (
    BEAM_COLOURS,
    BEAM_EXAGGERATION,
    BEAM_VIEW_HALF_WIDTH,
    viewer_reachable,
)

from flexlink.cli import main

AT = 0.8  # [s] the time of the screenshot
LENGTH = 2.3  # [m] the link (Table 3)
WINDOW = (1600, 1000)


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _why(log) -> str:
    """The viewer's own words for dying: its panic or error lines, else its last lines."""
    lines = [line.strip() for line in log.read_text(errors="replace").splitlines()
             if line.strip()]
    said = [line for line in lines if "panicked" in line or " ERROR " in line
            or "adapter" in line.lower()]
    return " / ".join((said or lines)[-3:]) or "no output"


def _connect(proc, url, log, timeout=60.0):
    """A client once the viewer answers its control API; a skip if it dies first (the
    gRPC server starts before the renderer, so a viewer without a graphics adapter
    listens for a moment, then panics)."""
    from rerun.experimental import ViewerClient

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.skip(f"the headless Rerun viewer cannot start here (exit status "
                        f"{proc.returncode}): {_why(log)}")
        if viewer_reachable(url):
            try:
                client = ViewerClient.connect(url)
                client.get_state()
                time.sleep(0.5)
                if proc.poll() is None:
                    return client
            except (ConnectionError, RuntimeError, OSError):
                pass
        time.sleep(0.2)
    pytest.skip(f"the headless Rerun viewer did not answer within {timeout:g} s: {_why(log)}")


@pytest.fixture(scope="module")
def viewer(tmp_path_factory):
    """A headless viewer on a free port, and a client connected to it."""
    exe = shutil.which("rerun")
    if exe is None:
        pytest.skip("no 'rerun' executable on PATH (it comes with rerun-sdk)")
    home = tmp_path_factory.mktemp("viewer")
    (home / "runtime").mkdir(mode=0o700)
    env = {**os.environ, "RERUN_APP_ONLY": "true", "XDG_RUNTIME_DIR": str(home / "runtime"),
           "XDG_CONFIG_HOME": str(home / "config"), "XDG_DATA_HOME": str(home / "data")}
    port = _free_port()
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    log = home / "viewer.log"
    with open(log, "w") as out:
        proc = subprocess.Popen(
            [exe, "--headless", "--port", str(port), "--bind", "127.0.0.1",
             "--window-size", f"{WINDOW[0]}x{WINDOW[1]}", "--hide-welcome-screen"],
            stdout=out, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    try:
        client = _connect(proc, url, log)
        yield client, home
    finally:
        # the `rerun` on PATH is a wrapper that starts the viewer binary as its child:
        # end the whole session, or the viewer outlives the suite (a viewer that
        # could not start has ended it already)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        _wait_for_group_to_end(proc.pid)


def _wait_for_group_to_end(pgid: int, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)
    os.killpg(pgid, signal.SIGKILL)


@pytest.fixture(scope="module")
def run_dir(fmu_cache, tmp_path_factory):
    os.environ["FLEXLINK_CACHE"] = str(fmu_cache)
    out = tmp_path_factory.mktemp("screenshot") / "run"
    result = CliRunner().invoke(main, ["cosim", "run", "--stop", "1.0", "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out


@pytest.fixture(scope="module")
def shown(viewer, run_dir):
    """The run opened in the viewer, the cursor at 0.8 s: its state and screenshots."""
    client, home = viewer
    client.open(str(run_dir / "run.rrd"))
    deadline = time.monotonic() + 60
    while True:
        state = client.get_state()
        if (state.recordings and not state.loading and state.views
                and any(t.end for r in state.recordings for t in r.timelines)):
            break
        assert time.monotonic() < deadline, "the viewer did not load the recording"
        time.sleep(0.2)
    client.set_time("time", duration=AT, play_state="paused")
    time.sleep(0.5)  # let it paint the frame at the new time
    state = client.get_state()
    beam = next(v for v in state.views if v.view_class == "2D")
    whole = home / "viewer.png"
    whole.write_bytes(client.take_screenshot())
    picture = home / "beam.png"
    picture.write_bytes(client.take_screenshot(beam.view_id))
    return state, whole, picture


def _results_at(run_dir, t):
    with open(run_dir / "results.csv") as fh:
        rows = list(csv.reader(fh))
    times = np.array([float(r[0]) for r in rows[1:]])
    k = int(np.argmin(np.abs(times - t)))
    return {name: float(v) for name, v in zip(rows[0], rows[1 + k], strict=True)}


def _pixels(image: np.ndarray, colour, tolerance=40) -> np.ndarray:
    """(x, y) of the pixels within ``tolerance`` of ``colour`` in every channel."""
    rgb = image[..., :3].astype(int)
    mask = np.all(np.abs(rgb - np.array(colour)) <= tolerance, axis=-1)
    ys, xs = np.nonzero(mask)
    return np.column_stack((xs, ys)).astype(float)


def test_every_panel_is_shown_without_a_report(shown):
    state, whole, _ = shown
    assert state.recordings[0].current_time == round(AT * 1e9)
    names = {v.name for v in state.views}
    for fragment in ("Beam", "Hub angle", "Tip deflection", "Torque", "q21: actual",
                     "theta_dot: actual", "q21_dot: actual", "Sliding variable s",
                     "Boundary layer Phi", "eta", "alpha"):
        assert any(fragment in name for name in names), fragment
    for view in state.views:
        assert view.reports == [], (view.name, view.reports)
    from matplotlib.image import imread

    image = imread(whole)
    assert image.shape[1] >= WINDOW[0] and image.shape[0] >= WINDOW[1]


def test_beam_view_frames_the_hub_the_reach_and_the_target(shown, run_dir):
    from matplotlib.image import imread

    _, _, picture = shown
    image = (imread(picture)[..., :3] * 255).round()
    height, width = image.shape[:2]
    hub = _pixels(image, BEAM_COLOURS["hub"])
    payload = _pixels(image, BEAM_COLOURS["payload"])
    reach = _pixels(image, BEAM_COLOURS["reach"])
    target = _pixels(image, BEAM_COLOURS["target"])
    assert len(hub) > 20 and len(payload) > 20 and len(reach) > 200 and len(target) > 50
    centre = hub.mean(axis=0)
    # the view is framed on the hub: it sits in the middle of the picture
    assert abs(centre[0] - width / 2) < 0.03 * width
    assert abs(centre[1] - height / 2) < 0.03 * height
    # the whole reach circle is in the picture: every octant, at one radius
    offset = reach - centre
    radius = np.hypot(*offset.T)
    assert np.std(radius) < 0.02 * np.median(radius)
    octants = np.floor((np.arctan2(-offset[:, 1], offset[:, 0]) + math.pi) / (math.pi / 4))
    assert set(octants.astype(int) % 8) == set(range(8))
    # ... and it takes the size the framing gives it (half-width 1.15 L in the short side)
    assert np.median(radius) == pytest.approx(min(width, height) / 2 / BEAM_VIEW_HALF_WIDTH,
                                              rel=0.05)
    # the payload is where the run puts it at 0.8 s (deflection exaggerated), y up
    row = _results_at(run_dir, AT)
    w = BEAM_EXAGGERATION * row["plant.tip_deflection"]
    expected = row["plant.theta"] + math.atan2(w, LENGTH)
    seen = payload.mean(axis=0) - centre
    assert math.atan2(-seen[1], seen[0]) == pytest.approx(expected, abs=math.radians(2))
    assert np.hypot(*seen) == pytest.approx(np.median(radius) * math.hypot(1, w / LENGTH),
                                            rel=0.04)
    # the set-point direction: theta_d = pi/2, straight up from the hub
    direction = target - centre
    angles = np.arctan2(-direction[:, 1], direction[:, 0])
    assert np.median(angles) == pytest.approx(math.pi / 2, abs=math.radians(3))
