"""The ``flexlink`` console entry point.

It handles SIGINT, SIGTERM and SIGHUP from the first moment of the process
(``cosim run`` defers them to its next step, ``sweep`` to its next check; elsewhere
they act at once), makes
a file size limit an ordinary write error instead of a kill (SIGXFSZ), starts
the Rerun recording process of a ``cosim run`` that records before importing
anything else (:mod:`~flexlink.orchestrator.rerun_process`), and turns
an unexpected exception into one line and exit code 1 (``FLEXLINK_DEBUG=1``
shows the traceback).
"""

from __future__ import annotations

import os
import signal
import sys


def _exit_before_start(signum: int, frame: object) -> None:
    """A signal before the command has set its own handlers: nothing has been written
    yet, so exit at once, as the shell expects (no traceback)."""
    os.write(2, b"Aborted.\n")
    os._exit(128 + signum)


for _name in ("SIGINT", "SIGTERM", "SIGHUP"):  # first: the imports below take a while
    if hasattr(signal, _name):
        signal.signal(getattr(signal, _name), _exit_before_start)

from pathlib import Path  # noqa: E402

__all__ = ["main"]


def main() -> None:
    """Run the command line."""
    from flexlink.orchestrator.stopping import PROCESS

    # The commands that write a run (or a sweep of runs) as a unit defer the signals
    # from the first moment, so that even a Ctrl-C while the FMUs load ends in one
    # consistent (interrupted) folder; elsewhere they act at once.
    PROCESS.install(defer=sys.argv[1:3] == ["cosim", "run"]
                    or sys.argv[1:2] in (["sweep"], ["paper"]))
    if hasattr(signal, "SIGXFSZ"):
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    from flexlink.orchestrator import rerun_process

    if rerun_process.rerun_wanted(sys.argv[1:]):
        rerun_process.prestart()  # rerun's import then overlaps all of the set-up
    try:
        import click

        from flexlink.cli import main as cli

        try:
            code = cli.main(prog_name="flexlink", standalone_mode=False)
        except click.exceptions.Abort:  # Ctrl-C in a command that acts on it at once
            raise KeyboardInterrupt from None
        except click.ClickException as exc:
            exc.show()
            sys.exit(exc.exit_code)
        sys.exit(code if isinstance(code, int) else 0)
    except KeyboardInterrupt:
        print("Aborted.", file=sys.stderr)
        sys.exit(130)
    except OSError as exc:
        if not _stdout_fails(exc):
            _unexpected(exc)
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - the exit's flush must not fail
        print(f"Error: cannot write to standard output ({exc.strerror or exc}); whatever "
              "the command wrote to files is in place", file=sys.stderr)
        sys.exit(2)
    except Exception as exc:  # noqa: BLE001 - the last line of defence: no traceback
        _unexpected(exc)


def _stdout_fails(exc: OSError) -> bool:
    """Whether the error came from writing the command's output (``click.echo``: a
    full disk, a closed pipe), not from anything the command did."""
    tb = exc.__traceback__
    while tb is not None and tb.tb_next is not None:
        tb = tb.tb_next
    if tb is None:
        return False
    code = tb.tb_frame.f_code
    return code.co_name == "echo" and Path(code.co_filename).parts[-2:] == ("click", "utils.py")


def _unexpected(exc: BaseException) -> None:
    """One line and exit 1 (the traceback with ``FLEXLINK_DEBUG=1``)."""
    if os.environ.get("FLEXLINK_DEBUG"):
        raise exc
    print(f"Error: flexlink failed unexpectedly ({type(exc).__name__}: {exc}); "
          "set FLEXLINK_DEBUG=1 for the traceback and please report it", file=sys.stderr)
    sys.exit(1)
