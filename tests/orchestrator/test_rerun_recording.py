"""The recording process's reading of the sink's messages: every row reaches the ``.rrd``,
blocks already waiting go to rerun as one, a stream cut short keeps what arrived."""

from __future__ import annotations

import json
import os
import threading
import time

import numpy as np
import pytest
import rerun.chunk as rc
from flexlink.orchestrator import rerun_recording
from flexlink.orchestrator.rerun_recording import (
    BLOCK,
    COLUMNS,
    END,
    ESTIMATE_STARTUP,
    HEADER,
    MILLIMETRE_VARIABLES,
    frame,
    serve,
)

COLUMN_NAMES = ["plant.theta", "plant.q1", "plant.q2"]


def _header(out_dir) -> bytes:
    return frame(HEADER, json.dumps({
        "mode": "save", "out_dir": str(out_dir), "roles": {"plant": "plant"}, "theta_d": 0.5,
        "plant_modes": 2, "url": None, "recording_id": "test"}).encode())


def _blocks(n_blocks: int, rows: int = 50) -> list[np.ndarray]:
    t = np.arange(n_blocks * rows) * 1e-3
    data = np.column_stack((t, np.sin(t), 1e-3 * np.cos(t), 1e-4 * t))
    return np.split(data, n_blocks)


def _serve(messages: list[bytes], monkeypatch, pause: float = 0.0):
    """Serve ``messages`` written to a pipe (``pause`` seconds after each block);
    the rows of each ``Recording.block`` call and the mode ``serve`` returned."""
    calls = []
    original = rerun_recording.Recording.block

    def counted(self, times, values):
        calls.append(len(times))
        return original(self, times, values)

    monkeypatch.setattr(rerun_recording.Recording, "block", counted)
    read_fd, write_fd = os.pipe()

    def write() -> None:
        with os.fdopen(write_fd, "wb", buffering=0) as pipe:
            for message in messages:
                pipe.write(message)
                if pause and message[:1] == BLOCK:
                    time.sleep(pause)

    writer = threading.Thread(target=write)
    writer.start()
    try:
        mode = serve(read_fd, warn=pytest.fail)
    finally:
        writer.join()
        os.close(read_fd)
    return calls, mode


def _recorded(path, entity: str) -> np.ndarray:
    rows = []
    for chunk in rc.RrdReader(path).stream():
        if chunk.entity_path != entity:
            continue
        batch = chunk.to_record_batch()
        if "Scalars:scalars" in batch.schema.names:
            times = batch.column("time").cast("int64").to_numpy() / 1e9
            rows += zip(times, (v[0] for v in batch.column("Scalars:scalars").to_pylist()),
                        strict=True)
    return np.array(sorted(rows))


def _messages(tmp_path, blocks, end=True) -> list[bytes]:
    return ([_header(tmp_path), frame(COLUMNS, json.dumps(COLUMN_NAMES).encode())]
            + [frame(BLOCK, b.tobytes()) for b in blocks] + ([frame(END)] if end else []))


def _assert_recorded(tmp_path, blocks) -> None:
    sent = np.vstack(blocks)
    for i, name in enumerate(COLUMN_NAMES, start=1):
        got = _recorded(tmp_path / "run.rrd", "/" + name.replace(".", "/"))
        np.testing.assert_allclose(got[:, 0], sent[:, 0], atol=1e-9)
        # lengths in mm, as the command line prints them; the rest as sent
        scale = 1e3 if name.partition(".")[2] in MILLIMETRE_VARIABLES else 1.0
        np.testing.assert_array_equal(got[:, 1], sent[:, i] * scale)


def test_blocks_already_waiting_go_to_rerun_as_one_and_every_row_is_recorded(
        tmp_path, monkeypatch):
    blocks = _blocks(8)
    calls, mode = _serve(_messages(tmp_path, blocks), monkeypatch)
    assert mode == "save"
    # The writer is far ahead of a reader that opens a recording first: whatever
    # waits when a block is read goes with it.
    assert sum(calls) == 8 * 50 and len(calls) < 8
    _assert_recorded(tmp_path, blocks)


def test_blocks_arriving_one_at_a_time_go_one_at_a_time(tmp_path, monkeypatch):
    blocks = _blocks(4)
    messages = _messages(tmp_path, blocks)
    # Header and columns first, with time to open the recording; then each block alone.
    calls, _ = _serve(messages, monkeypatch, pause=0.3)
    assert calls == [50, 50, 50, 50]
    _assert_recorded(tmp_path, blocks)


def test_a_stream_cut_before_its_end_keeps_every_block_that_arrived(tmp_path, monkeypatch):
    blocks = _blocks(5)
    calls, mode = _serve(_messages(tmp_path, blocks, end=False), monkeypatch)
    assert mode == "save" and sum(calls) == 5 * 50
    _assert_recorded(tmp_path, blocks)


def test_estimates_of_the_start_up_go_to_their_own_panel_in_mm_with_the_papers_names(
        tmp_path, monkeypatch):
    columns = ["plant.q1", "plant.theta_dot", "observer.q1_hat", "observer.theta_dot_hat",
               "plant.theta"]
    t = np.arange(100) * 1e-3
    transient = np.where(t < ESTIMATE_STARTUP, -80.0, 0.0)  # the observer's first ms
    data = np.column_stack((t, 1e-3 * np.cos(t), np.sin(t), 1e-3 * np.cos(t) + transient,
                            np.sin(t) + transient, 0.1 * t))
    header = frame(HEADER, json.dumps({
        "mode": "save", "out_dir": str(tmp_path),
        "roles": {"plant": "plant", "observer": "observer"}, "theta_d": None,
        "plant_modes": 1, "url": None, "recording_id": "test"}).encode())
    _serve([header, frame(COLUMNS, json.dumps(columns).encode()),
            frame(BLOCK, data.tobytes()), frame(END)], monkeypatch)
    rrd = tmp_path / "run.rrd"
    first = int(round(ESTIMATE_STARTUP / 1e-3))
    main = _recorded(rrd, "/observer/q1_hat")
    early = _recorded(rrd, "/observer_startup/q1_hat")
    np.testing.assert_allclose(main[:, 0], t[first:], atol=1e-9)
    np.testing.assert_allclose(early[:, 0], t[:first], atol=1e-9)
    np.testing.assert_array_equal(main[:, 1], 1e3 * data[first:, 3])  # mm
    assert np.all(early[:, 1] < -70e3)  # the transient, in its own panel
    assert np.abs(_recorded(rrd, "/observer/theta_dot_hat")[:, 1]).max() <= 1.0  # rad/s
    error = _recorded(rrd, "/estimation_error/q1")
    np.testing.assert_allclose(error[:, 1], 0.0, atol=1e-9)  # after the start-up only
    assert error[0, 0] == pytest.approx(ESTIMATE_STARTUP)
    legends = {}
    for chunk in rc.RrdReader(rrd).stream():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name.endswith(":names"):
                legends[chunk.entity_path] = batch.column(name).to_pylist()[0][0]
    assert legends["/plant/q1"] == "q21 (actual)"
    assert legends["/observer/q1_hat"] == "q21 (estimate)"
    assert legends["/estimation_error/q1"] == "q21 error"
