"""Stream a co-simulation to Rerun: batched signals, the deflected beam, a blueprint.

Signals are sent in blocks with ``rr.send_columns`` (one call per signal and
block, never one ``rr.log`` per sample) under ``/<instance>/<variable>``. The
beam is drawn every :data:`BEAM_FRAME_INTERVAL` seconds of simulated time from
the plant's modal coordinates and the mode shapes of the physics core, with the
deflection exaggerated by :data:`BEAM_EXAGGERATION`. The blueprint opens on
panels like the paper's figures.
"""

from __future__ import annotations

import socket
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from urllib.parse import urlparse

import numpy as np

from .metrics import ESTIMATED_STATES
from .observers import Observer

__all__ = [
    "RerunSink", "BEAM_EXAGGERATION", "BEAM_FRAME_INTERVAL", "DEFAULT_URL", "parse_rerun_mode",
    "viewer_reachable", "split_url", "stuck", "CLOSE_TIMEOUT",
]

#: Factor applied to the elastic deflection in the beam picture.
BEAM_EXAGGERATION = 20.0
#: Simulated time between two beam pictures [s].
BEAM_FRAME_INTERVAL = 0.01
_BEAM_POINTS = 41
#: Where ``--rerun connect`` sends without a URL (the viewer's default).
DEFAULT_URL = "rerun+http://127.0.0.1:9876/proxy"


def _warn_stderr(message: str) -> None:
    print(f"Warning: {message}", file=sys.stderr)


#: How long closing the sink may take before the run gives up on the viewer [s].
CLOSE_TIMEOUT = 5.0
#: The HTTP/2 connection preface and an empty SETTINGS frame (RFC 9113, 3.4).
_HTTP2_HELLO = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])
_STUCK: list[str] = []


def split_url(url: str) -> tuple[str, int]:
    """``(host, port)`` of a ``rerun+http://host:port/proxy`` URL.

    Raises
    ------
    ValueError
        If the URL cannot be parsed or its port is out of range, naming it.
    """
    try:
        parsed = urlparse(url.replace("rerun+", "", 1))
        port = parsed.port
    except ValueError as exc:
        raise ValueError(f"--rerun connect={url}: not a URL ({exc}); expected "
                         f"e.g. {DEFAULT_URL}") from None
    if parsed.scheme not in ("http", "https") or not parsed.hostname:
        raise ValueError(f"--rerun connect={url}: expected rerun+http://HOST:PORT/proxy, "
                         f"e.g. {DEFAULT_URL}")
    return parsed.hostname, port or 9876


def viewer_reachable(url: str, timeout: float = 0.5) -> bool:
    """Whether a gRPC server (a Rerun viewer) answers at the URL's host and port.

    rerun's gRPC sink does not fail when nobody listens: it retries (about 5 s at
    connect and 5 s at exit), and a listener that accepts TCP but never answers
    (a frozen viewer) makes it wait forever at exit. So the master asks first: it
    opens an HTTP/2 connection and expects the server's SETTINGS frame.
    """
    host, port = split_url(url)
    try:
        with socket.create_connection((host, port), timeout=timeout) as conn:
            conn.settimeout(timeout)
            conn.sendall(_HTTP2_HELLO)
            reply = conn.recv(9)
    except OSError:
        return False
    return len(reply) >= 4 and reply[3] == 4  # frame type 4: SETTINGS


def stuck() -> list[str]:
    """Sinks whose viewer did not take the signals in time (the process must then exit
    without waiting for rerun's own shutdown, which would wait for ever)."""
    return list(_STUCK)


def parse_rerun_mode(text: str) -> tuple[str, str | None]:
    """``save``, ``spawn``, ``off``, ``connect`` or ``connect=URL`` -> (mode, url)."""
    mode, _, url = text.partition("=")
    if mode not in ("save", "spawn", "connect", "off") or (url and mode != "connect"):
        raise ValueError(
            f"--rerun {text!r}: allowed: save, spawn, connect, connect=URL, off")
    if url:
        split_url(url)
    return mode, (url or None)


class RerunSink(Observer):
    """Receives blocks of results from the master and forwards them to Rerun.

    Parameters
    ----------
    mode : str
        ``save`` (an ``.rrd`` in ``out_dir``), ``spawn``, ``connect`` or ``off``.
    out_dir : Path
        Output folder (``save``).
    roles : dict
        Which instance is the plant, the controller and the observer.
    theta_d : float
        Set-point drawn on the hub-angle panel.
    plant_modes : int
        Elastic modes of the plant (for the beam picture).
    url : str, optional
        gRPC URL for ``connect``.
    """

    def __init__(self, mode, out_dir: Path, roles, theta_d: float, plant_modes: int,
                 url: str | None = None, recording_id: str = "flexlink",
                 warn: Callable[[str], None] = _warn_stderr) -> None:
        import rerun as rr

        self.rr = rr
        self._warn = warn
        self.columns: list[str] = []
        self.mode = mode
        self.roles = roles
        self.theta_d = theta_d
        self.path: Path | None = None
        self.rec = rr.RecordingStream("flexlink", recording_id=recording_id)
        blueprint = self._blueprint()
        if mode == "save":
            self.path = Path(out_dir) / "run.rrd"
            self.rec.save(self.path, default_blueprint=blueprint)
        elif mode == "spawn":
            try:
                self.rec.spawn(default_blueprint=blueprint)
            except Exception as exc:  # noqa: BLE001 - no viewer: warn and go on
                reason = str(exc).strip().splitlines()[0] if str(exc).strip() else repr(exc)
                warn(f"could not start the Rerun viewer ({reason}); the run goes on without "
                     "live signals")
                self.mode = "off"
        elif mode == "connect":
            target = url or DEFAULT_URL
            if viewer_reachable(target):
                self.rec.connect_grpc(target, default_blueprint=blueprint)
            else:
                warn(f"no Rerun viewer listening at {target}; the run goes on without live "
                     "signals")
                self.mode = "off"
        self._index: dict[str, int] = {}
        self._next_frame = 0.0
        if self.mode != "off":
            rr.log("/beam/link", rr.LineStrips2D.from_fields(radii=0.02), static=True,
                   recording=self.rec)
            rr.log("/beam/payload", rr.Points2D.from_fields(radii=0.06), static=True,
                   recording=self.rec)
        self._beam = None
        plant = roles.get("plant")
        if plant is not None:
            from ..physics import LinkModel, LinkParameters

            model = LinkModel(LinkParameters(n_modes=plant_modes))
            x = np.linspace(0.0, model.params.length, _BEAM_POINTS)
            self._beam = (x, model.mode_shapes(x), plant_modes)

    # ------------------------------------------------------------------ blueprint
    def _blueprint(self):
        import rerun.blueprint as rrb

        plant = self.roles.get("plant", "plant")
        controller = self.roles.get("controller", "controller")
        angles = [f"/{plant}/theta", "/reference/theta_d"]
        if "sensor" in self.roles:  # what the observer is given, beside the true angle
            angles.append(f"/{self.roles['sensor']}/theta_measured")
        views = [
            rrb.TimeSeriesView(name="Hub angle vs theta_d", origin="/", contents=angles),
            rrb.TimeSeriesView(name="Tip deflection", origin="/",
                               contents=[f"/{plant}/tip_deflection"]),
            rrb.TimeSeriesView(name="Torque", origin="/", contents=[f"/{controller}/tau"]),
            rrb.TimeSeriesView(name="Estimation errors", origin="/estimation_error"),
            rrb.TimeSeriesView(name="Controller s, Phi, eta, alpha", origin="/",
                               contents=[f"/{controller}/s", f"/{controller}/phi",
                                         f"/{controller}/eta", f"/{controller}/alpha"]),
            rrb.Spatial2DView(name=f"Beam (deflection x{BEAM_EXAGGERATION:g})", origin="/beam"),
        ]
        return rrb.Blueprint(rrb.Grid(*views), collapse_panels=True)

    # ----------------------------------------------------------------- streaming
    def start(self, columns, grid=None) -> None:
        self.columns = list(columns)
        self._index = {c: i for i, c in enumerate(self.columns)}

    def block(self, times: np.ndarray, values: np.ndarray) -> None:
        """Send one block of communication points."""
        if self.mode == "off" or len(times) == 0:
            return
        rr = self.rr
        index = [rr.TimeColumn("time", duration=np.asarray(times, dtype=float))]
        for i, name in enumerate(self.columns):
            rr.send_columns("/" + name.replace(".", "/"), indexes=index,
                            columns=rr.Scalars.columns(scalars=values[:, i]), recording=self.rec)
        if self.theta_d is not None:
            rr.send_columns("/reference/theta_d", indexes=index,
                            columns=rr.Scalars.columns(scalars=np.full(len(times), self.theta_d)),
                            recording=self.rec)
        plant, observer = self.roles.get("plant"), self.roles.get("observer")
        if plant and observer:
            for est, true in ESTIMATED_STATES.items():
                a, b = f"{observer}.{est}", f"{plant}.{true}"
                if a in self._index and b in self._index:
                    err = values[:, self._index[a]] - values[:, self._index[b]]
                    rr.send_columns(f"/estimation_error/{true}", indexes=index,
                                    columns=rr.Scalars.columns(scalars=err), recording=self.rec)
        if self._beam is not None:
            self._draw_beam(times, values)

    def _draw_beam(self, times, values) -> None:
        rr = self.rr
        x, shapes, modes = self._beam
        plant = self.roles["plant"]
        col = self._index
        frames = []
        for k, t in enumerate(times):
            if t + 1e-12 >= self._next_frame:
                frames.append(k)
                self._next_frame = t + BEAM_FRAME_INTERVAL
        if not frames:
            return
        theta = values[frames, col[f"{plant}.theta"]]
        names = [f"{plant}.q1"] + ([f"{plant}.q2"] if modes == 2 else [])
        q = values[np.ix_(frames, [col[n] for n in names])]
        w = BEAM_EXAGGERATION * (q @ shapes)  # (frames, points)
        c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
        strips = np.stack((x * c - w * s, x * s + w * c), axis=-1)
        index = [rr.TimeColumn("time", duration=np.asarray(times)[frames])]
        rr.send_columns("/beam/link", indexes=index,
                        columns=rr.LineStrips2D.columns(strips=list(strips)), recording=self.rec)
        rr.send_columns("/beam/payload", indexes=index,
                        columns=rr.Points2D.columns(positions=strips[:, -1, :]),
                        recording=self.rec)

    def finish(self, result=None) -> None:
        self.close()

    def close(self, timeout: float = CLOSE_TIMEOUT) -> None:
        """Flush and disconnect, giving up (with a warning) after ``timeout`` seconds."""
        if self.mode == "off":
            return
        mode, self.mode = self.mode, "off"

        def finish() -> None:
            self.rec.flush(timeout_sec=timeout)
            self.rec.disconnect()

        closer = threading.Thread(target=finish, name="rerun-close", daemon=True)
        closer.start()
        closer.join(timeout)
        if closer.is_alive():
            _STUCK.append(mode)
            self._warn(f"the Rerun viewer did not take the signals within {timeout:g} s "
                       "(is it frozen?); the run's results are written without it")
