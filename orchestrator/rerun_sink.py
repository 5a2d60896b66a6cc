"""Stream a co-simulation to Rerun: batched signals, the deflected beam, a blueprint.

Signals are sent in blocks with ``rr.send_columns`` (one call per signal and
block, never one ``rr.log`` per sample) under ``/<instance>/<variable>``. The
beam is drawn every :data:`BEAM_FRAME_INTERVAL` seconds of simulated time from
the plant's modal coordinates and the mode shapes of the physics core, with the
deflection exaggerated by :data:`BEAM_EXAGGERATION`. The blueprint opens on
panels like the paper's figures.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from .metrics import ESTIMATED_STATES

__all__ = ["RerunSink", "BEAM_EXAGGERATION", "BEAM_FRAME_INTERVAL", "parse_rerun_mode"]

#: Factor applied to the elastic deflection in the beam picture.
BEAM_EXAGGERATION = 20.0
#: Simulated time between two beam pictures [s].
BEAM_FRAME_INTERVAL = 0.01
_BEAM_POINTS = 41


def parse_rerun_mode(text: str) -> tuple[str, str | None]:
    """``save``, ``spawn``, ``off``, ``connect`` or ``connect=URL`` -> (mode, url)."""
    mode, _, url = text.partition("=")
    if mode not in ("save", "spawn", "connect", "off") or (url and mode != "connect"):
        raise ValueError(
            f"--rerun {text!r}: allowed: save, spawn, connect, connect=URL, off")
    return mode, (url or None)


class RerunSink:
    """Receives blocks of results from the master and forwards them to Rerun.

    Parameters
    ----------
    columns : list of str
        ``instance.variable`` of the result columns.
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

    def __init__(self, columns, mode, out_dir: Path, roles, theta_d: float, plant_modes: int,
                 url: str | None = None, recording_id: str = "flexlink") -> None:
        import rerun as rr

        self.rr = rr
        self.columns = list(columns)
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
                warnings.warn(f"could not start the Rerun viewer ({exc}); the run goes on "
                              "without live signals", stacklevel=2)
                self.mode = "off"
        elif mode == "connect":
            try:
                self.rec.connect_grpc(url, default_blueprint=blueprint)
            except Exception as exc:  # noqa: BLE001
                warnings.warn(f"could not reach the Rerun viewer at {url or 'the default URL'} "
                              f"({exc}); the run goes on without live signals", stacklevel=2)
                self.mode = "off"
        self._index = {c: i for i, c in enumerate(self.columns)}
        self._next_frame = 0.0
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
        views = [
            rrb.TimeSeriesView(name="Hub angle vs theta_d", origin="/",
                               contents=[f"/{plant}/theta", "/reference/theta_d"]),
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
    def __call__(self, times: np.ndarray, values: np.ndarray) -> None:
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
        for k, t in enumerate(times):
            if t + 1e-12 < self._next_frame:
                continue
            self._next_frame = t + BEAM_FRAME_INTERVAL
            theta = values[k, col[f"{plant}.theta"]]
            q = [values[k, col[f"{plant}.q1"]]]
            if modes == 2:
                q.append(values[k, col[f"{plant}.q2"]])
            w = BEAM_EXAGGERATION * (np.asarray(q) @ shapes)
            c, s = np.cos(theta), np.sin(theta)
            pts = np.column_stack((x * c - w * s, x * s + w * c))
            self.rec.set_time("time", duration=float(t))
            rr.log("/beam/link", rr.LineStrips2D([pts], radii=0.02), recording=self.rec)
            rr.log("/beam/payload", rr.Points2D([pts[-1]], radii=0.06), recording=self.rec)

    def close(self) -> None:
        """Flush and disconnect."""
        if self.mode != "off":
            self.rec.flush()
            self.rec.disconnect()
