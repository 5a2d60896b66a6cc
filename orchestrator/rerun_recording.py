"""What flexlink draws in Rerun: batched signals, the framed beam, the blueprint.

Signals are sent in blocks with ``rr.send_columns`` (one call per signal and
block, never one ``rr.log`` per sample) under ``/<instance>/<variable>``. The
beam is drawn every :data:`BEAM_FRAME_INTERVAL` seconds of simulated time from
the plant's modal coordinates and the mode shapes of the physics core, with the
deflection exaggerated by :data:`BEAM_EXAGGERATION`, in a view framed on the
whole reach: the hub at the origin, the circle the payload can sweep, and the
direction of ``theta_d``, with y up (Rerun's 2-D views point y down, so the
picture is mirrored on the way out: the angle grows counter-clockwise as in the
paper's Fig. 1). The blueprint (sent once the columns are known) opens on the
panels of the paper's figures, one per signal and scale: hub angle against
``theta_d``, tip deflection, torque, each estimated state against the actual
one (with its error a tab away), and the controller's ``s``, ``Phi``, ``eta``,
``alpha`` each in its own panel.

This module runs in a process of its own (``python -m
flexlink.orchestrator.rerun_recording``, started by
:class:`~flexlink.orchestrator.rerun_sink.RerunSink`): importing rerun and
encoding the recording then cost the co-simulation nothing, and a viewer that
stops answering cannot hold the master. It reads its instructions as framed
messages on stdin (:func:`serve`) and reports warnings, one per line, on stdout.
"""

from __future__ import annotations

import json
import os
import select
import struct
import sys
from pathlib import Path

import numpy as np

from .metrics import ESTIMATED_STATES

__all__ = ["Recording", "serve", "blueprint_for", "BEAM_EXAGGERATION", "BEAM_FRAME_INTERVAL",
           "BEAM_VIEW_HALF_WIDTH", "BEAM_COLOURS", "HEADER", "COLUMNS", "BLOCK", "END",
           "frame", "ESTIMATE_STARTUP", "MILLIMETRE_VARIABLES", "PAPER_NAMES"]

#: Factor applied to the elastic deflection in the beam picture.
BEAM_EXAGGERATION = 20.0
#: Half-width of the beam view, in link lengths: the reach plus the exaggerated
#: deflection (20 x 15 mm is 0.13 L) and a margin.
BEAM_VIEW_HALF_WIDTH = 1.15
#: Colours of the beam picture (RGB), distinct from the viewer's own, so that a
#: screenshot can be measured (tests/orchestrator/test_rerun_viewer.py).
BEAM_COLOURS = {"link": (66, 135, 245), "payload": (255, 0, 255), "hub": (255, 215, 0),
                "reach": (0, 190, 90), "target": (255, 120, 0)}
#: Colours of the time series: a state, its estimate, the set-point.
_ACTUAL, _ESTIMATE, _REFERENCE = (235, 235, 235), (240, 70, 70), (80, 150, 255)
#: Simulated time between two beam pictures [s].
BEAM_FRAME_INTERVAL = 0.01
#: The observer's start-up [s] (its start-up stage and the controllers' ``t_on``): its
#: estimates before it go to a panel of their own, so that their transient (tens of
#: rad/s, tenths of a metre) does not set the scale of the estimate panels.
ESTIMATE_STARTUP = 0.02
#: Variables recorded in millimetres (mm, mm/s), as the command line prints lengths.
MILLIMETRE_VARIABLES = frozenset({"tip_deflection", "q1", "q2", "q1_dot", "q2_dot",
                                  "q1_hat", "q1_dot_hat"})
#: The paper's names of the states, for legends and titles (its q21 is the plant's q1).
PAPER_NAMES = {"theta": "theta", "q1": "q21", "theta_dot": "theta_dot", "q1_dot": "q21_dot"}
_BEAM_POINTS = 41


#: Message kinds between the sink and this process (1 byte, then 8 bytes of length).
HEADER, COLUMNS, BLOCK, END = b"H", b"C", b"B", b"E"
_FRAME = struct.Struct("<cQ")
#: Bytes asked of the pipe at a time.
_READ_SIZE = 1 << 16
#: At most this many bytes of waiting blocks go to rerun as one.
_COALESCED_BYTES = 16 << 20


def frame(kind: bytes, payload: bytes = b"") -> bytes:
    """One message: its kind, its length, its bytes."""
    return _FRAME.pack(kind, len(payload)) + payload


class Recording:
    """The Rerun recording of one run: where it goes, the scene, the blocks of signals.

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
        gRPC URL for ``connect`` (the sink probed it already).
    warn : callable
        Where a warning goes.
    """

    def __init__(self, mode, out_dir: Path, roles, theta_d: float, plant_modes: int,
                 url: str | None = None, recording_id: str = "flexlink",
                 warn=print) -> None:
        import rerun as rr

        self.rr = rr
        self._warn = warn
        self.columns: list[str] = []
        self.mode = mode
        self.roles = roles
        self.theta_d = theta_d
        self.path: Path | None = None
        self.rec = rr.RecordingStream("flexlink", recording_id=recording_id)
        self.plant_modes = plant_modes
        if mode == "save":
            self.path = Path(out_dir) / "run.rrd"
            self.rec.save(self.path)
        elif mode == "spawn":
            from .rerun_process import spawn_port

            try:
                self.rec.spawn(port=spawn_port())
            except Exception as exc:  # noqa: BLE001 - no viewer: warn and go on
                reason = str(exc).strip().splitlines()[0] if str(exc).strip() else repr(exc)
                warn(f"could not start the Rerun viewer ({reason}); the run goes on without "
                     "live signals")
                self.mode = "off"
        elif mode == "connect":
            self.rec.connect_grpc(url)
        self._index: dict[str, int] = {}
        self._next_frame = 0.0
        self._beam = None
        self.length = None
        plant = roles.get("plant")
        if plant is not None:
            from ..physics import LinkModel, LinkParameters

            model = LinkModel(LinkParameters(n_modes=plant_modes))
            self.length = model.params.length
            x = np.linspace(0.0, self.length, _BEAM_POINTS)
            self._beam = (x, model.mode_shapes(x), plant_modes)
        if self.mode != "off" and self._beam is not None:
            self._log_scene()

    def _log_scene(self) -> None:
        """The static parts of the beam picture: hub, reach, target direction."""
        rr, rec, length = self.rr, self.rec, self.length
        colours = BEAM_COLOURS
        rr.log("/beam/link", rr.LineStrips2D.from_fields(radii=0.02, colors=[colours["link"]],
                                                         draw_order=20.0),
               static=True, recording=rec)
        rr.log("/beam/payload", rr.Points2D.from_fields(radii=0.07, colors=[colours["payload"]],
                                                        draw_order=30.0),
               static=True, recording=rec)
        rr.log("/beam/hub", rr.Points2D([[0.0, 0.0]], radii=0.08, colors=[colours["hub"]],
                                        draw_order=40.0), static=True, recording=rec)
        angle = np.linspace(0.0, 2.0 * np.pi, 241)
        circle = _screen(np.stack((length * np.cos(angle), length * np.sin(angle)), axis=-1))
        rr.log("/beam/reach", rr.LineStrips2D([circle], radii=0.008, colors=[colours["reach"]],
                                              draw_order=5.0), static=True, recording=rec)
        if self.theta_d is not None:
            tip = length * np.array([np.cos(self.theta_d), np.sin(self.theta_d)])
            rr.log("/beam/target",
                   rr.LineStrips2D([_screen(np.array([[0.0, 0.0], tip]))], radii=0.012,
                                   colors=[colours["target"]], draw_order=10.0,
                                   labels=[f"theta_d = {self.theta_d:.4g} rad"]),
                   static=True, recording=rec)

    # ----------------------------------------------------------------- streaming
    def start(self, columns, grid=None) -> None:
        self.columns = list(columns)
        self._index = {c: i for i, c in enumerate(self.columns)}
        self._display_scale = np.array(
            [1e3 if c.partition(".")[2] in MILLIMETRE_VARIABLES else 1.0 for c in self.columns])
        if self.mode == "off":
            return
        rr = self.rr
        self.rec.send_blueprint(
            blueprint_for(self.roles, self.columns, self.length, self.theta_d is not None),
            make_active=True, make_default=True)
        plant, observer = self.roles.get("plant"), self.roles.get("observer")
        for est, true in ESTIMATED_STATES.items():
            for instance, variable, colour, what in ((plant, true, _ACTUAL, "actual"),
                                                     (observer, est, _ESTIMATE, "estimate")):
                if instance and f"{instance}.{variable}" in self._index:
                    name = PAPER_NAMES[true]
                    rr.log(f"/{instance}/{variable}",
                           rr.SeriesLines(colors=[colour], names=[f"{name} ({what})"]),
                           static=True, recording=self.rec)
                    if instance == observer:
                        rr.log(f"/observer_startup/{variable}",
                               rr.SeriesLines(colors=[colour], names=[f"{name} (estimate)"]),
                               static=True, recording=self.rec)
            if plant and observer and f"{observer}.{est}" in self._index:
                rr.log(f"/estimation_error/{true}",
                       rr.SeriesLines(names=[f"{PAPER_NAMES[true]} error"]), static=True,
                       recording=self.rec)
        if self.theta_d is not None:
            rr.log("/reference/theta_d", rr.SeriesLines(colors=[_REFERENCE], names=["theta_d"]),
                   static=True, recording=self.rec)

    def block(self, times: np.ndarray, values: np.ndarray) -> None:
        """Send one block of communication points."""
        if self.mode == "off" or len(times) == 0:
            return
        rr = self.rr
        times = np.asarray(times, dtype=float)
        index = [rr.TimeColumn("time", duration=times)]
        values = values * self._display_scale  # a copy: SI in results.csv, mm here
        observer = self.roles.get("observer")
        first = int(np.searchsorted(times, ESTIMATE_STARTUP - 1e-9))  # first after start-up
        for i, name in enumerate(self.columns):
            instance, _, variable = name.partition(".")
            path = "/" + name.replace(".", "/")
            if instance == observer and variable in ESTIMATED_STATES and first > 0:
                self._send(f"/observer_startup/{variable}", times[:first], values[:first, i])
                self._send(path, times[first:], values[first:, i])
            else:
                rr.send_columns(path, indexes=index, columns=rr.Scalars.columns(
                    scalars=values[:, i]), recording=self.rec)
        if self.theta_d is not None:
            rr.send_columns("/reference/theta_d", indexes=index,
                            columns=rr.Scalars.columns(scalars=np.full(len(times), self.theta_d)),
                            recording=self.rec)
        plant, observer = self.roles.get("plant"), self.roles.get("observer")
        if plant and observer:
            for est, true in ESTIMATED_STATES.items():
                a, b = f"{observer}.{est}", f"{plant}.{true}"
                if a in self._index and b in self._index:
                    err = values[first:, self._index[a]] - values[first:, self._index[b]]
                    self._send(f"/estimation_error/{true}", times[first:], err)
        if self._beam is not None:
            self._draw_beam(times, values / self._display_scale)

    def _send(self, path: str, times: np.ndarray, scalars: np.ndarray) -> None:
        if len(times):
            self.rr.send_columns(path, indexes=[self.rr.TimeColumn("time", duration=times)],
                                 columns=self.rr.Scalars.columns(scalars=scalars),
                                 recording=self.rec)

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
        strips = _screen(np.stack((x * c - w * s, x * s + w * c), axis=-1))
        index = [rr.TimeColumn("time", duration=np.asarray(times)[frames])]
        rr.send_columns("/beam/link", indexes=index,
                        columns=rr.LineStrips2D.columns(strips=list(strips)), recording=self.rec)
        rr.send_columns("/beam/payload", indexes=index,
                        columns=rr.Points2D.columns(positions=strips[:, -1, :]),
                        recording=self.rec)

    def close(self) -> None:
        """Flush and disconnect (the sink bounds how long this process may take)."""
        if self.mode != "off":
            self.mode = "off"
            self.rec.flush()
            self.rec.disconnect()


def _screen(points: np.ndarray) -> np.ndarray:
    """Points ``(..., 2)`` in the arm's plane (y up) as Rerun's 2-D view draws them (y down)."""
    return points * np.array([1.0, -1.0])


def blueprint_for(roles: dict[str, str], columns: list[str], length: float | None,
                  with_reference: bool):
    """The default layout: the framed beam and the hub angle on the left, one panel per
    signal of a different scale on the right.

    Parameters
    ----------
    roles : dict
        Which instance plays the plant, the observer and the controller.
    columns : list of str
        ``instance.variable`` of every signal (a panel is made only for those there).
    length : float or None
        Link length [m]: the beam view shows ``BEAM_VIEW_HALF_WIDTH`` of it around the hub.
    with_reference : bool
        Whether ``/reference/theta_d`` is logged.
    """
    import rerun.blueprint as rrb

    present = set(columns)
    plant, observer, controller, sensor = (roles.get(r) for r in
                                           ("plant", "observer", "controller", "sensor"))

    def has(instance, variable):
        return instance is not None and f"{instance}.{variable}" in present

    def series(name, *paths):
        return rrb.TimeSeriesView(name=name, origin="/", contents=list(paths))

    def estimated(unit, true):
        label = PAPER_NAMES[true]
        est = next(e for e, t in ESTIMATED_STATES.items() if t == true)
        actual = series(f"{label}: actual and estimated [{unit}]", f"/{plant}/{true}",
                        f"/{observer}/{est}")
        if not has(observer, est):
            return series(f"{label} [{unit}]", f"/{plant}/{true}")
        return rrb.Tabs(actual, series(f"{label} estimation error [{unit}]",
                                       f"/estimation_error/{true}"), active_tab=0)

    left = []
    if has(plant, "theta") and length is not None:
        half = BEAM_VIEW_HALF_WIDTH * length
        left.append(rrb.Spatial2DView(
            name=f"Beam (deflection x{BEAM_EXAGGERATION:g}; hub, reach, theta_d)",
            origin="/beam",
            visual_bounds=rrb.VisualBounds2D(x_range=[-half, half], y_range=[-half, half])))
    if has(plant, "theta"):
        hub = series("Hub angle theta and theta_d [rad]", f"/{plant}/theta",
                     *(["/reference/theta_d"] if with_reference else []),
                     # what the observer is given, beside the true angle
                     *([f"/{sensor}/theta_measured"] if has(sensor, "theta_measured") else []))
        left.append(rrb.Tabs(hub, series("theta estimation error [rad]",
                                         "/estimation_error/theta"), active_tab=0)
                    if has(observer, "theta_hat") else hub)
    right = []
    if has(plant, "tip_deflection"):
        right.append(series("Tip deflection W(L,t) [mm]", f"/{plant}/tip_deflection"))
    if has(controller, "tau"):
        right.append(series("Torque tau [N m]", f"/{controller}/tau"))
    for unit, true in (("mm", "q1"), ("rad/s", "theta_dot"), ("mm/s", "q1_dot")):
        if has(plant, true):
            right.append(estimated(unit, true))
    startup = [series(f"{PAPER_NAMES[true]} estimate, start-up (t < {ESTIMATE_STARTUP:g} s) "
                      f"[{unit}]", f"/observer_startup/{est}")
               for (est, true), unit in zip(ESTIMATED_STATES.items(),
                                            ("rad", "mm", "rad/s", "mm/s"), strict=True)
               if has(observer, est)]
    if startup:
        right.append(rrb.Tabs(*startup, active_tab=0))
    for variable, label in (("s", "Sliding variable s [rad/s]"),
                            ("phi", "Boundary layer Phi [rad/s]"),
                            ("eta", "eta (fuzzy-tuned) [rad/s^2]"),
                            ("alpha", "alpha (V2 law) [rad/s^2]")):
        if has(controller, variable):
            right.append(series(label, f"/{controller}/{variable}"))
    parts = []
    if left:
        parts.append(rrb.Vertical(*left, row_shares=[3, 2][:len(left)]))
    if right:
        parts.append(rrb.Grid(*right, grid_columns=3))
    layout = rrb.Horizontal(*parts, column_shares=[2, 3][:len(parts)]) if parts else \
        rrb.Grid(rrb.TimeSeriesView(name="Signals", origin="/"))
    return rrb.Blueprint(layout, collapse_panels=True)


class _Frames:
    """The messages on a file descriptor, and whether another one is waiting already."""

    def __init__(self, fd: int) -> None:
        self._fd = fd
        self._buffer = bytearray()

    def _fill(self, size: int) -> None:
        while len(self._buffer) < size:
            chunk = os.read(self._fd, max(_READ_SIZE, size - len(self._buffer)))
            if not chunk:
                raise EOFError("the sink closed the stream")
            self._buffer += chunk

    def next(self) -> tuple[bytes, bytes]:
        """The next message's kind and payload (waits for it)."""
        self._fill(_FRAME.size)
        kind, size = _FRAME.unpack_from(self._buffer)
        self._fill(_FRAME.size + size)
        payload = bytes(self._buffer[_FRAME.size:_FRAME.size + size])
        del self._buffer[:_FRAME.size + size]
        return kind, payload

    def waiting(self) -> bool:
        """Whether part of another message is here or on its way (no wait)."""
        return bool(self._buffer) or bool(select.select([self._fd], [], [], 0.0)[0])


def serve(fd: int, warn=print) -> str | None:
    """Record what the sink sends on the file descriptor ``fd``: a header, the columns,
    blocks, the end; the recording's mode (None without a header).

    The header (JSON) says where the recording goes (``mode``, ``out_dir``, ``url``)
    and what it shows (``roles``, ``theta_d``, ``plant_modes``, ``recording_id``); a
    block is an array of float64 rows whose first column is the time. Blocks that are
    already waiting when one arrives (this process fell behind the run, as it does
    while rerun is still being imported) are sent to rerun as one: each block costs
    rerun about 6 ms whatever its length.
    """
    frames = _Frames(fd)
    recording = None
    mode = None
    pending: list[bytes] = []

    def send_pending() -> None:
        if pending:
            data = np.frombuffer(b"".join(pending), dtype=np.float64).reshape(
                -1, len(recording.columns) + 1)
            pending.clear()
            recording.block(data[:, 0], data[:, 1:])

    try:
        while True:
            kind, payload = frames.next()
            if kind == BLOCK and recording is not None:
                pending.append(payload)
                if frames.waiting() and sum(map(len, pending)) < _COALESCED_BYTES:
                    continue
                send_pending()
                continue
            send_pending()  # (nothing is pending without a recording)
            if kind == HEADER:
                h = json.loads(payload)
                recording = Recording(h["mode"], Path(h["out_dir"]), h["roles"], h["theta_d"],
                                      h["plant_modes"], h["url"], h["recording_id"], warn)
                mode = h["mode"]
            elif kind == COLUMNS and recording is not None:
                recording.start(json.loads(payload))
            elif kind == END:
                break
    except EOFError:
        pass  # the run ended without saying so: keep what was recorded
    finally:
        send_pending()
        if recording is not None:
            recording.close()
    return mode


def _end_with_the_run() -> None:
    """Die with the run's process (Linux): in a session of its own, this process gets no
    terminal signal, and a recording left behind by a killed run serves no one."""
    parent = os.getppid()
    try:
        import ctypes
        import signal

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # the run ended before the request took effect
        os._exit(0)


def _main() -> None:
    _end_with_the_run()
    import rerun  # noqa: F401 - at once: the sink may start this process before the run

    def warn(message: str) -> None:
        print(message, flush=True)

    if serve(sys.stdin.fileno(), warn) == "save":
        # close() flushed the .rrd to its file; the interpreter's teardown of rerun,
        # pyarrow and numpy (0.15-0.19 s on a 2-core machine) would only keep the run,
        # which waits for this process, from ending.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)


if __name__ == "__main__":
    _main()
