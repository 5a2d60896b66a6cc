"""What a host that is not a Python process may set to choose the Python of the FMUs.

pythonfmu's runtime embeds CPython without linking to it. Each FMU records the
Python it was built with (``resources/flexlink-python.txt``: its shared
libpython and the site-packages holding numpy, scipy and pythonfmu), and its
binary loads that libpython itself in a process that has none, so a C host
(fmuCheck, fmusim, libcosim) needs no environment on the machine the FMUs were
built on. Elsewhere, or for another Python, two variables override the record:
``FLEXLINK_LIBPYTHON`` (the libpython to load) and ``PYTHONPATH`` (searched
before the recorded folders). When no libpython loads, the FMU's binary logs,
through the host's FMI logger, what it tried and what to set
(:data:`HOST_ENVIRONMENT_TEMPLATE`).
"""

from __future__ import annotations

from ..fmus.native import python_folders, shared_libpython

__all__ = ["HOST_ENVIRONMENT_TEMPLATE", "LIBPYTHON_VARIABLE", "host_environment"]

#: The environment variable naming the libpython an FMU loads (read by its binary).
LIBPYTHON_VARIABLE = "FLEXLINK_LIBPYTHON"

#: The two lines with placeholders (for documents: no machine's paths).
HOST_ENVIRONMENT_TEMPLATE = (
    f"export {LIBPYTHON_VARIABLE}=<python-prefix>/lib/libpython3.<minor>.so.1.0",
    "export PYTHONPATH=<site-packages holding numpy, scipy and pythonfmu>",
)


def host_environment() -> list[str]:
    """The shell lines that make a non-Python host use this Python for the FMUs.

    Optional where the FMUs were built by this Python (they record it); needed to
    run them with another one, or after moving them to another machine.

    Returns
    -------
    list of str
        ``export FLEXLINK_LIBPYTHON=...`` (the shared libpython of the Python running
        this function) and ``export PYTHONPATH=...`` (the ``site-packages`` folders
        that hold numpy, scipy and pythonfmu for it).

    Raises
    ------
    RuntimeError
        If this Python has no shared libpython (built without ``--enable-shared``).
    """
    import sysconfig

    lib = shared_libpython()
    if lib is None:
        raise RuntimeError(
            "this Python has no shared libpython (no libpython*.so in "
            f"{sysconfig.get_config_var('LIBDIR')}): a non-Python host cannot load the FMUs "
            "with it (build Python --enable-shared)")
    return [f"export {LIBPYTHON_VARIABLE}={lib}", f"export PYTHONPATH={':'.join(python_folders())}"]
