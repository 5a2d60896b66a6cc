"""FMU instances kept from one run to the next, reset instead of loaded again.

A run normally instantiates its FMUs and frees them at the end. A process that runs
many points one after the other (a sweep worker) hands :meth:`CoSimulation.run
<flexlink.orchestrator.master.CoSimulation.run>` an :class:`InstancePool`: at the
end of a run every instance is terminated (``fmi2Terminate``) and kept; the next
run that needs the same FMU under the same instance name gets it back after
``fmi2Reset``, which FMI 2.0 defines as the state right after ``fmi2Instantiate``
(pythonfmu answers it with a new slave object). A run that ended with an FMU
failure frees its instances instead: an instance that answered ``fmi2Error`` is
not trusted to reset.

A pool belongs to one thread (each run's participants are its own while it runs);
:func:`thread_pool` gives each thread of a process its own.
"""

from __future__ import annotations

import threading

from .archive import FmuArchive
from .errors import FmuCallError
from .fmi import FmuInstance, open_instance

__all__ = ["InstancePool", "thread_pool"]


class InstancePool:
    """Idle FMU instances by (FMU file digest, instance name).

    Attributes
    ----------
    instantiated : int
        Instances made with ``fmi2Instantiate`` through the pool.
    reused : int
        Instances handed out again after ``fmi2Reset``.
    """

    def __init__(self) -> None:
        self._idle: dict[tuple[str, str], FmuInstance] = {}
        self.instantiated = 0
        self.reused = 0

    def __len__(self) -> int:
        return len(self._idle)

    def acquire(self, name: str, archive: FmuArchive) -> FmuInstance:
        """An instance of ``archive`` called ``name``: a kept one after ``fmi2Reset``,
        else a new one.

        Raises
        ------
        FmuCallError
            If a new instance cannot be made (a kept one that refuses to reset is
            freed and replaced).
        """
        kept = self._idle.pop((archive.digest, name), None)
        if kept is not None:
            try:
                kept.reset()
            except FmuCallError:
                kept.free()
            else:
                self.reused += 1
                return kept
        instance = open_instance(name, archive)
        self.instantiated += 1
        return instance

    def release(self, instance: FmuInstance, archive: FmuArchive, reusable: bool) -> None:
        """Take ``instance`` back after a run: kept (terminated) when ``reusable`` and
        the pool has none of its kind idle, else freed. Never raises."""
        key = (archive.digest, instance.name)
        if reusable and key not in self._idle:
            try:
                instance.terminate()
            except FmuCallError:
                instance.free()
                return
            self._idle[key] = instance
        else:
            instance.free()

    def close(self) -> None:
        """Free every idle instance."""
        idle, self._idle = self._idle, {}
        for instance in idle.values():
            instance.free()


_LOCAL = threading.local()


def thread_pool() -> InstancePool:
    """This thread's pool (made on first use, kept for the thread's life)."""
    pool = getattr(_LOCAL, "pool", None)
    if pool is None:
        pool = _LOCAL.pool = InstancePool()
    return pool
