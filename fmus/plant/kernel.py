"""The compiled plant kernel (``kernel.c``) through ctypes.

One call of ``flexlink_plant_step`` is one communication step of
:class:`~flexlink.fmus.plant.integrator.ZohStepper` with the limit check and the
signals of :class:`~flexlink.fmus.plant.core.PlantCore` folded in. The matrices
are computed here in Python, by the same code as the Python path: the model's
coefficients once per instance (:class:`_Model`), the phi-functions once per step
length (:class:`_Step`, from :meth:`ZohStepper.matrices`).

Where the library comes from (:func:`load_kernel`):

- inside an FMU, ``binaries/linux64/`` + :data:`LIBRARY_NAME`, beside the FMU's
  own binary (``flexlink.fmus.build`` compiles it with the status shim); an FMU
  without it (another platform) steps in Python;
- outside an FMU (tests, the reference runner), compiled on first use from
  ``kernel.c`` next to this file into ``$FLEXLINK_CACHE/kernels/<hash>/`` (keyed
  by the source and the compiler flags, like the FMU cache), then reused.

A missing library or compiler means the Python path, with a warning.
"""

from __future__ import annotations

import ctypes
import importlib
import sys
import warnings
from pathlib import Path

import numpy as np

__all__ = ["LIBRARY_NAME", "KERNEL_SOURCE", "PlantKernel", "load_kernel"]

#: File name of the kernel library in an FMU's ``binaries/<platform>/``.
LIBRARY_NAME = "flexlink_plant_kernel.so"

#: The C source (present in the source tree, not in an FMU).
KERNEL_SOURCE = Path(__file__).with_name("kernel.c")

_MAX_MODES = 2
_MAX_COORDS = _MAX_MODES + 1
_MAX_STATES = 2 * _MAX_COORDS
_N_SIGNALS = 10

_Double = ctypes.c_double


def _matrix(rows: int, cols: int):
    return (_Double * cols) * rows


class _Model(ctypes.Structure):
    """``PlantModel`` of kernel.c: the coefficients of one link model."""

    _fields_ = [
        ("n_coords", ctypes.c_int),
        ("m0_inv", _matrix(_MAX_COORDS, _MAX_COORDS)),
        ("u", _Double * _MAX_COORDS),
        ("modal_mass", _matrix(_MAX_MODES, _MAX_MODES)),
        ("centrifugal", _matrix(_MAX_MODES, _MAX_MODES)),
        ("stiffness", _Double * _MAX_MODES),
        ("coupling", _Double * _MAX_MODES),
        ("hub_inertia", _Double),
        ("tip_shape", _Double * _MAX_MODES),
        ("length", _Double),
        ("velocity_limit", _Double),
    ]


class _Step(ctypes.Structure):
    """``PlantStep`` of kernel.c: the matrices of one communication step length."""

    _fields_ = [
        ("substeps", ctypes.c_int),
        ("half_exp", _matrix(_MAX_STATES, _MAX_STATES)),
        ("half_phi1", _matrix(_MAX_STATES, _MAX_COORDS)),
        ("full_exp", _matrix(_MAX_STATES, _MAX_STATES)),
        ("weights", _matrix(_MAX_STATES, _MAX_COORDS) * 4),
    ]


def _fill(field, values: np.ndarray) -> None:
    """Copy a (possibly smaller) matrix or vector into a fixed-size ctypes field."""
    view = np.ctypeslib.as_array(field)
    view[...] = 0.0
    view[tuple(slice(0, n) for n in values.shape)] = values


class PlantKernel:
    """The loaded kernel library (shared by every core that uses it; never copied).

    Parameters
    ----------
    path : str or Path
        The shared library.

    Raises
    ------
    OSError
        If it cannot be loaded or its structs do not match this module's.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = str(path)
        # PyDLL: the call keeps the GIL (a microsecond of C that calls no Python); a
        # CDLL call releases it, and in a host that steps FMUs on several threads
        # (libcosim) each release wakes the threads waiting for it.
        lib = ctypes.PyDLL(self.path)
        for name, struct in (("model", _Model), ("step", _Step)):
            size = getattr(lib, f"flexlink_plant_{name}_size")
            size.restype, size.argtypes = ctypes.c_size_t, []
            if size() != ctypes.sizeof(struct):
                raise OSError(f"{self.path}: Plant{name.title()} is {size()} bytes, "
                              f"kernel.py expects {ctypes.sizeof(struct)}")
        self.step = lib.flexlink_plant_step
        self.step.restype = ctypes.c_int
        self.step.argtypes = [ctypes.POINTER(_Model), ctypes.POINTER(_Step), _Double,
                              ctypes.POINTER(_Double), ctypes.POINTER(_Double)]
        self.signals = lib.flexlink_plant_signals
        self.signals.restype = None
        self.signals.argtypes = [ctypes.POINTER(_Model), ctypes.POINTER(_Double),
                                 ctypes.POINTER(_Double)]
        self._lib = lib

    def __deepcopy__(self, memo) -> PlantKernel:
        return self  # a library, not state (FMU state copies share it)

    def model(self, model, stepper, velocity_limit: float) -> _Model:
        """The ``PlantModel`` of a :class:`~flexlink.physics.LinkModel` and its stepper."""
        nm = model.n_modes
        if not 1 <= nm <= _MAX_MODES:
            raise ValueError(f"n_modes = {nm}: the kernel has room for 1 to {_MAX_MODES}")
        out = _Model()
        out.n_coords = model.n_coordinates
        _fill(out.m0_inv, stepper.rest_mass_inverse)
        _fill(out.u, stepper.rest_mass_inverse[:, 0])
        _fill(out.modal_mass, model.modal_mass)
        _fill(out.centrifugal, model.modal_mass - model.stiffening)
        _fill(out.stiffness, np.diag(model.stiffness)[:nm])
        _fill(out.coupling, model.coupling)
        out.hub_inertia = model.hub_inertia
        _fill(out.tip_shape, model.tip_shape)
        out.length = model.params.length
        out.velocity_limit = velocity_limit
        return out

    @staticmethod
    def step_matrices(stepper, h: float) -> _Step:
        """The ``PlantStep`` for step length ``h`` (matrices from the Python stepper)."""
        mats, substeps = stepper.matrices(h)
        nc = stepper.model.n_coordinates
        out = _Step()
        out.substeps = substeps
        _fill(out.half_exp, mats.half_exp)
        _fill(out.half_phi1, mats.half_phi1)
        _fill(out.full_exp, mats.full_exp)
        view = np.ctypeslib.as_array(out.weights)
        view[...] = 0.0
        for g in range(4):
            view[g, : 2 * nc, :nc] = mats.weights[:, g * nc : (g + 1) * nc]
        return out


def new_buffers() -> tuple[ctypes.Array, ctypes.Array]:
    """A state buffer and a signal buffer for :meth:`PlantKernel.step`."""
    return (_Double * _MAX_STATES)(), (_Double * _N_SIGNALS)()


_LOADED: dict[str, PlantKernel | None] = {}


def load_kernel(resources: str | Path | None = None) -> PlantKernel | None:
    """The plant kernel for an FMU's ``resources`` folder, or built from the sources.

    Parameters
    ----------
    resources : str or Path, optional
        The FMU's ``resources`` folder (pythonfmu's ``Fmi2Slave.resources``); the
        library is ``../binaries/linux64/`` (FMI 3.0: ``x86_64-linux``) +
        :data:`LIBRARY_NAME`. Without it (a slave or core used outside an FMU), the
        library is compiled from
        :data:`KERNEL_SOURCE` into the flexlink cache once.

    Returns
    -------
    PlantKernel or None
        None when there is no kernel for this platform (the caller steps in
        Python).
    """
    key = str(resources)
    if key not in _LOADED:
        _LOADED[key] = _load(resources)
    return _LOADED[key]


def _load(resources: str | Path | None) -> PlantKernel | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        if resources is not None:
            # FMI 2.0's platform folder, or FMI 3.0's
            found = [p for p in (Path(resources).parent / "binaries" / f / LIBRARY_NAME
                                 for f in ("linux64", "x86_64-linux")) if p.exists()]
            if not found:
                return None
            path = found[0]
        elif KERNEL_SOURCE.exists():
            # The source tree only. Imported by name: a relative import statement
            # would make the FMU build vendor the builder into the plant FMU.
            native = importlib.import_module("..native", __package__)
            path = native.cached_plant_kernel()
        else:
            return None
        return PlantKernel(path)
    except (OSError, RuntimeError) as exc:
        warnings.warn(f"the compiled plant kernel is unavailable, stepping in Python: {exc}",
                      RuntimeWarning, stacklevel=3)
        return None
