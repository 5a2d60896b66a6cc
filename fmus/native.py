"""The C parts of an FMU, compiled with the host's ``cc`` with fixed flags.

The status shim (``status_shim.c``: the FMU's binary, in front of pythonfmu's
runtime) and the C libraries an FMU ships beside it (:data:`C_LIBRARIES`: the
plant's compiled kernel). Fixed flags, no timestamps, no paths: the same source
gives the same bytes. Also where built things are cached (:func:`default_cache_dir`),
and the record of the building Python that the shim loads in a host that is not a
Python process (:func:`python_record`).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

from .plant.kernel import KERNEL_SOURCE, LIBRARY_NAME

__all__ = ["SHIM_SOURCE", "SHIM3_SOURCE", "C_LIBRARIES", "LIBRARY_CFLAGS", "PYTHON_RECORD",
           "compile_shim", "compile_library", "cached_plant_kernel", "default_cache_dir",
           "shared_libpython", "python_folders", "python_record"]

SHIM_SOURCE = Path(__file__).resolve().parent / "status_shim.c"
#: The FMI 3.0 FMUs' binary, in front of pythonfmu3's runtime.
SHIM3_SOURCE = Path(__file__).resolve().parent / "status_shim3.c"
#: What both shims do with Python (finding it, the fast path), included by each.
SHIM_COMMON = Path(__file__).resolve().parent / "shim_python.h"


def compile_shim(workdir: Path, source: Path = SHIM_SOURCE) -> bytes:
    """Compile ``status_shim.c`` (the FMU's Linux binary; ``SHIM3_SOURCE`` for FMI 3.0)
    and return its bytes."""
    import fmpy

    headers = Path(fmpy.__file__).parent / "c-code"
    out = workdir / f"{source.stem}.so"
    cmd = [
        "cc", "-shared", "-fPIC", "-O2", "-Wall", "-I", str(headers), "-I", str(source.parent),
        "-o", str(out), str(source), "-ldl", "-pthread",
    ]
    try:
        subprocess.run(cmd, check=True, capture_output=True, text=True)
    except FileNotFoundError:
        raise RuntimeError("building an FMU needs a C compiler (cc) for its status shim") from None
    except subprocess.CalledProcessError as exc:
        raise RuntimeError(f"compiling {source.name} failed:\n{exc.stderr}") from None
    return out.read_bytes()


#: C libraries an FMU ships in ``binaries/linux64/`` beside its binary: (source, file name).
C_LIBRARIES: dict[str, tuple[tuple[Path, str], ...]] = {
    "plant": ((KERNEL_SOURCE, LIBRARY_NAME),),
}

#: Fixed flags (no timestamps, no paths, no machine tuning): the same source gives the
#: same bytes. No floating-point contraction, so each operation rounds as in Python.
LIBRARY_CFLAGS = ("-shared", "-fPIC", "-O2", "-Wall", "-ffp-contract=off")


def compile_library(source: Path, out: Path) -> bytes:
    """Compile one of :data:`C_LIBRARIES` with ``cc`` to ``out``; return its bytes."""
    cmd = ["cc", *LIBRARY_CFLAGS, "-o", str(out), str(source), "-lm"]
    try:
        subprocess.run(cmd, check=True, capture_output=True, text=True)
    except FileNotFoundError:
        raise RuntimeError(f"compiling {source.name} needs a C compiler (cc)") from None
    except subprocess.CalledProcessError as exc:
        raise RuntimeError(f"compiling {source.name} failed:\n{exc.stderr}") from None
    return out.read_bytes()


def cached_plant_kernel(cache_dir: Path | None = None) -> Path:
    """The plant kernel compiled from the sources, for use outside an FMU.

    Built once into ``<cache>/kernels/<hash>/`` (the hash of the source and the
    flags) and reused; see :func:`flexlink.fmus.plant.kernel.load_kernel`.
    """
    digest = hashlib.sha256(" ".join(LIBRARY_CFLAGS).encode() + KERNEL_SOURCE.read_bytes())
    folder = (cache_dir or default_cache_dir()) / "kernels" / digest.hexdigest()[:16]
    target = folder / LIBRARY_NAME
    if not target.exists():
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=folder) as tmp:
            built = Path(tmp) / LIBRARY_NAME
            compile_library(KERNEL_SOURCE, built)
            built.replace(target)  # atomic: concurrent builders never see half a file
    return target


def default_cache_dir() -> Path:
    """Where built FMUs are cached: ``$FLEXLINK_CACHE`` or ``~/.cache/flexlink``."""
    root = os.environ.get("FLEXLINK_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "flexlink"


#: The file in an FMU's ``resources/`` naming the Python it was built with.
PYTHON_RECORD = "flexlink-python.txt"


def shared_libpython() -> Path | None:
    """The shared libpython of the running Python, or None if it has none.

    ``LIBDIR`` with ``INSTSONAME`` (``libpython3.11.so.1.0``), else ``LDLIBRARY``;
    a Python built without ``--enable-shared`` has neither as a file.
    """
    libdir = Path(sysconfig.get_config_var("LIBDIR") or "")
    for name in ("INSTSONAME", "LDLIBRARY"):
        soname = str(sysconfig.get_config_var(name) or "")
        if ".so" in soname and (libdir / soname).is_file():  # not a static libpython3.x.a
            return libdir / soname
    return None


def python_folders() -> list[str]:
    """The ``site-packages`` folders holding numpy, scipy and pythonfmu for this Python.

    The first folder on ``sys.path`` holding the package beside its installed
    metadata (``<name>-<version>.dist-info``): in a process that has loaded an FMU,
    pythonfmu's runtime has put the FMU's ``resources/`` (with a copy of pythonfmu,
    without its binaries, and no metadata) ahead of site-packages, and an import
    search would find that copy. Neither imports the packages (scipy takes 0.1 s)
    nor :mod:`importlib.metadata` (20-40 ms of every command's start-up).
    """
    folders: list[str] = []
    for name in ("numpy", "scipy", "pythonfmu"):
        folder = _installed_folder(name)
        if folder is None:
            raise RuntimeError(f"{name} is not installed in this Python ({sys.executable})")
        if folder not in folders:
            folders.append(folder)
    return folders


def _installed_folder(name: str) -> str | None:
    """The first ``sys.path`` folder with package ``name`` and its distribution's metadata."""
    for entry in sys.path:
        folder = Path(entry or os.curdir)
        if not (folder / name).is_dir():
            continue
        # the iterator closed on leaving (an unclosed one warns when any() stops early)
        with contextlib.suppress(OSError), os.scandir(folder) as children:
            if any(child.name.startswith(f"{name}-")
                   and child.name.endswith((".dist-info", ".egg-info"))
                   for child in children):
                return str(folder.resolve())
    return None


@functools.cache
def python_record() -> bytes:
    """What an FMU records of the Python building it (:data:`PYTHON_RECORD`).

    Its version, its shared libpython (empty if it has none), the folders of
    :func:`python_folders` and its ``PYTHONHOME`` (``prefix[:exec_prefix]``). In a
    host that is not a Python process the FMU's binary loads that libpython
    (``FLEXLINK_LIBPYTHON`` overrides it), for a Python of that version puts the
    folders on its path after the host's ``PYTHONPATH`` and, when the libpython is the
    recorded one and the host sets no ``PYTHONHOME``, starts it with that home: else
    Python would take its standard library from the first ``python3`` on the host's
    ``PATH``, which may belong to another installation.
    """
    lib = shared_libpython()
    home = sys.base_prefix if sys.base_exec_prefix == sys.base_prefix else (
        f"{sys.base_prefix}{os.pathsep}{sys.base_exec_prefix}")
    lines = [
        "# The Python this FMU was built with, for hosts that are not Python processes:",
        "# FLEXLINK_LIBPYTHON overrides libpython; PYTHONPATH comes before pythonpath;",
        "# home is PYTHONHOME (unless the host sets it) when libpython is the one loaded.",
        f"version={sys.version_info.major}.{sys.version_info.minor}",
        f"libpython={lib or ''}",
        f"pythonpath={os.pathsep.join(python_folders())}",
        f"home={home}",
    ]
    return ("\n".join(lines) + "\n").encode()
