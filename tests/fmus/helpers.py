"""Drive an FMU through fmpy's low-level FMU2Slave API in tests."""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path

from flexlink.orchestrator.fmi import logging_callbacks
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave


class Instance:
    """An instantiated FMU with name-based get/set and captured log messages."""

    def __init__(self, fmu: Path, name: str = "instance", unzipdir: str | None = None):
        self.md = read_model_description(str(fmu))
        self.unzipdir = unzipdir or extract(str(fmu))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.types = {v.name: v.type for v in self.md.modelVariables}
        self.messages: list[tuple[int, str]] = []
        self.slave = FMU2Slave(
            guid=self.md.guid, unzipDirectory=self.unzipdir,
            modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name,
        )
        callbacks = logging_callbacks(self.messages)
        self._callbacks = callbacks  # ctypes objects must outlive the instance
        self.slave.instantiate(loggingOn=False, callbacks=callbacks)

    def set(self, **values) -> None:
        for name, value in values.items():
            kind = self.types[name]
            setter = {"Real": self.slave.setReal, "Integer": self.slave.setInteger,
                      "Boolean": self.slave.setBoolean}[kind]
            setter([self.vr[name]], [value])

    def get(self, *names: str) -> list[float]:
        return self.slave.getReal([self.vr[n] for n in names])

    def initialize(self, start_time: float = 0.0, **params) -> None:
        self.slave.setupExperiment(startTime=start_time)
        self.slave.enterInitializationMode()
        self.set(**params)
        self.slave.exitInitializationMode()

    def free(self) -> None:
        self.slave.terminate()
        self.slave.freeInstance()


@contextmanager
def instance(fmu: Path, name: str = "instance", **params):
    inst = Instance(fmu, name)
    try:
        inst.initialize(**params)
        yield inst
    finally:
        try:
            inst.free()
        except Exception:  # noqa: BLE001 - an instance in error may refuse terminate
            inst.slave.freeInstance()


def observer_of_kind(fmu: Path, kind: str, name: str, **params) -> Instance:
    """An observer instance of ``kind`` initialized with ``params`` (``kind`` is a String
    parameter: set by hand, as fmpy's ``Instance.set`` takes numbers)."""
    inst = Instance(fmu, name)
    inst.slave.setupExperiment(startTime=0.0)
    inst.slave.enterInitializationMode()
    inst.slave.setString([inst.vr["kind"]], [kind])
    inst.set(**params)
    inst.slave.exitInitializationMode()
    return inst
