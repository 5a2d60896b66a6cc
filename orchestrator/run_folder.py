"""A run's output folder, written as a unit.

A run never writes into ``--out`` itself. It takes a lock next to it
(``.<name>.lock``, held with ``flock`` for as long as the process lives, so a
second run into the same folder is refused and a killed run releases it), writes
every file into a fresh sibling ``.<name>.partial-<pid>``, and when the run has
ended (complete, failed, interrupted or terminated) swaps that folder into place
with one atomic ``renameat2(RENAME_EXCHANGE)``. ``--out`` therefore always holds
exactly one run: the previous one, or the new one with every file from it. A run
killed before the swap leaves the previous folder intact and its partial sibling
as debris, which the next run into the same folder removes.

Only a folder flexlink wrote is ever replaced. Each committed folder holds a
manifest, :data:`MANIFEST` (every entry the run wrote); before anything runs,
``--out`` must be absent, empty, or hold exactly the entries of its manifest.
A folder with anything else in it (a user's files, plots drawn into it later)
is refused with a :class:`ForeignFolderError` naming what is there, and nothing
is touched. A symbolic link as ``--out`` is followed: the run lands in its target.
"""

from __future__ import annotations

import ctypes
import errno
import fcntl
import json
import os
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path

from .errors import ConfigError

__all__ = ["RunFolder", "FolderBusyError", "ForeignFolderError", "MANIFEST",
           "foreign_entries"]

#: The manifest a committed folder holds: the relative paths of every entry written.
MANIFEST = ".flexlink-manifest.json"
#: What folders written before the manifest existed held (a run's or a sweep's files):
#: such a folder, with nothing else at its top, is recognised as flexlink's.
_UNMARKED_ENTRIES = frozenset({"config.toml", "results.csv", "run.rrd", "summary.json",
                               "sweep.csv", "sweep.json", "runs"})
#: How many foreign entries a refusal names before it counts the rest.
_NAMED = 5

_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


#: The longest suffix flexlink adds to ``--out``'s name for a sibling it makes
#: (``.`` before, ``.partial-<pid>.previous`` or ``.salvage`` after).
_STAGING_SUFFIX = "." + ".partial-4294967295.previous"


def _name_max(folder: Path) -> int:
    """The longest file name the file system of ``folder`` (or its nearest existing
    parent) allows, in bytes."""
    for probe in (folder, *folder.parents):
        try:
            return os.pathconf(probe, "PC_NAME_MAX")
        except (OSError, ValueError):
            continue
    return 255


class FolderBusyError(ConfigError):
    """Another run holds the output folder."""


class ForeignFolderError(ConfigError):
    """The output folder holds entries that flexlink did not write."""


def _walk(root: Path) -> Iterator[str]:
    """Every entry below ``root`` as a relative POSIX path (links not followed)."""
    for folder, dirs, files in os.walk(root):
        base = Path(folder).relative_to(root)
        for name in (*dirs, *files):
            yield (base / name).as_posix()


def foreign_entries(out: Path) -> list[str]:
    """The entries of ``out`` that no flexlink run wrote (empty for an absent folder).

    Parameters
    ----------
    out : Path
        An existing or absent folder.

    Returns
    -------
    list of str
        Relative paths, sorted, folders with a trailing ``/`` (a foreign folder is
        named once, not with its contents).
    """
    if not out.is_dir():
        return []
    manifest = out / MANIFEST
    try:
        written = set(json.loads(manifest.read_text())["entries"])
    except FileNotFoundError:
        top = {p.name for p in out.iterdir()}
        if top & {"summary.json", "sweep.json"} and top <= _UNMARKED_ENTRIES:
            return []
        return sorted(f"{p.name}/" if p.is_dir() and not p.is_symlink() else p.name
                      for p in out.iterdir())
    except (OSError, ValueError, KeyError, TypeError):
        return [MANIFEST]
    foreign: list[str] = []
    for folder, dirs, files in os.walk(out):
        base = Path(folder).relative_to(out)
        for name in list(dirs):
            entry = (base / name).as_posix()
            if entry not in written:
                dirs.remove(name)  # named once, not walked
                foreign.append(entry if (out / entry).is_symlink() else f"{entry}/")
        foreign += [e for e in ((base / n).as_posix() for n in files)
                    if e not in written and e != MANIFEST]
    return sorted(foreign)


def _write_manifest(folder: Path) -> None:
    entries = sorted(_walk(folder))
    (folder / MANIFEST).write_text(json.dumps({"written_by": "flexlink",
                                               "entries": entries}) + "\n")


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux ``renameat2``); False where unsupported."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                          ctypes.c_uint]
    if renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP):
        return False
    raise OSError(code, os.strerror(code), str(a))


class RunFolder:
    """The output folder of one run.

    Parameters
    ----------
    out : Path
        The folder the user names (``--out``).

    Raises
    ------
    ConfigError
        If ``out`` exists and is not a folder, or its parent cannot hold it.
    ForeignFolderError
        If ``out`` holds entries that no flexlink run wrote.
    """

    def __init__(self, out: Path) -> None:
        given = str(out)
        # A link is followed, so that the swap replaces its target, not the link.
        self.out = Path(os.path.realpath(out))
        if self.out != Path(os.path.abspath(out)):
            shown = f"{given!r} (a link to {str(self.out)!r})"
        elif given != str(self.out):
            shown = f"{given!r} ({str(self.out)!r})"
        else:
            shown = repr(given)
        room = _name_max(self.out.parent) - len(_STAGING_SUFFIX)
        if len(os.fsencode(self.out.name)) > room:
            short = given if len(given) <= 60 else given[:60] + "..."
            raise ConfigError(f"--out {short!r}: the folder's name is "
                              f"{len(os.fsencode(self.out.name))} bytes long; at most {room} "
                              "fit here (the file system's limit, less what flexlink adds "
                              "for its staging folder beside it)")
        if self.out.exists() and not self.out.is_dir():
            raise ConfigError(f"--out {shown}: exists and is not a folder")
        if self.out.parent == self.out:
            raise ConfigError(f"--out {shown}: the file system root cannot be a run folder")
        self._shown = shown
        self.check()
        self.staging: Path | None = None
        self._lock_fd: int | None = None

    def check(self) -> None:
        """Refuse an ``out`` that holds entries no flexlink run wrote.

        Raises
        ------
        ForeignFolderError
            Naming the folder and (the first few of) the foreign entries.
        """
        try:
            foreign = foreign_entries(self.out)
        except OSError as exc:
            raise ConfigError(f"--out {self._shown}: cannot be read "
                              f"({exc.strerror or exc})") from None
        if foreign:
            named = ", ".join(foreign[:_NAMED])
            if len(foreign) > _NAMED:
                named += f" and {len(foreign) - _NAMED} more"
            raise ForeignFolderError(
                f"--out {self._shown}: the folder holds files flexlink did not write "
                f"({named}); a run replaces its folder whole, so it only writes into an "
                "absent or empty folder or one a flexlink run wrote: choose another --out")

    @property
    def lock_path(self) -> Path:
        return self.out.parent / f".{self.out.name}.lock"

    def _debris(self) -> list[Path]:
        prefix = f".{self.out.name}.partial-"
        return [p for p in self.out.parent.iterdir() if p.name.startswith(prefix)]

    def acquire(self, salvage: Callable[[Path], None] | None = None) -> Path:
        """Lock the folder, clear the debris of killed runs, make the staging folder.

        Parameters
        ----------
        salvage : callable, optional
            Called with each debris folder (a killed run's staging folder) while
            the lock is held, before it is removed (a sweep resumes from it).

        Returns
        -------
        Path
            The staging folder to write every file into.

        Raises
        ------
        FolderBusyError
            If another run holds the lock (the message names its process).
        OSError
            If the parent folder cannot be created or written.
        """
        self.out.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise FolderBusyError(
                f"--out {str(self.out)!r}: another flexlink run (process {holder}) is writing "
                "into it; wait for it to end or choose another --out") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._lock_fd = fd
        try:
            self.check()  # again under the lock: the folder may have changed since
        except ConfigError:
            self.release()
            raise
        for stale in self._debris():
            if salvage is not None:
                salvage(stale)
            shutil.rmtree(stale, ignore_errors=True)
        self.staging = self.out.parent / f".{self.out.name}.partial-{os.getpid()}"
        self.staging.mkdir()
        return self.staging

    def commit(self) -> None:
        """Put the staging folder in place of ``out`` (atomically where the system can)."""
        assert self.staging is not None
        _write_manifest(self.staging)
        if not self.out.exists():
            os.rename(self.staging, self.out)
        elif _exchange(self.staging, self.out):
            shutil.rmtree(self.staging, ignore_errors=True)
        else:  # two renames: ``out`` is missing only between them
            previous = self.staging.with_name(self.staging.name + ".previous")
            os.rename(self.out, previous)
            os.rename(self.staging, self.out)
            shutil.rmtree(previous, ignore_errors=True)
        self.staging = None

    def abandon(self) -> None:
        """Drop the staging folder; ``out`` keeps the previous run."""
        if self.staging is not None:
            shutil.rmtree(self.staging, ignore_errors=True)
            self.staging = None

    def release(self) -> None:
        """Unlock (the lock file stays: removing it would race with a waiting run)."""
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None
