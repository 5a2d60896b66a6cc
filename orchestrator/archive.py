"""FMU files as the master uses them: the model description parsed once, the archive
extracted once.

An ``.fmu`` is extracted into ``<cache>/unpacked/<sha256 of the file>/`` (the
cache of :func:`flexlink.fmus.native.default_cache_dir`) the first time it is
used, atomically (a concurrent run either sees the whole folder or makes its
own), and reused by every later run: nothing is left in the temp directory.
Within one process an archive is opened once per path and content; across
processes its parsed model description is kept beside the extracted folder
(pickled, per fmpy version), so a run reads a small file instead of importing
lxml and parsing the XML (about 30 ms of a run's start for three FMUs).
"""

from __future__ import annotations

import hashlib
import os
import pickle
import shutil
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import fmpy
from fmpy import read_model_description
from fmpy.model_description import ModelDescription

__all__ = ["FmuArchive", "open_fmu", "unpack_dir", "file_sha256"]


@dataclass(frozen=True)
class FmuArchive:
    """One FMU file, ready to instantiate.

    Attributes
    ----------
    path : Path
        The ``.fmu`` file.
    description : ModelDescription
        Its model description (parsed once).
    unzipdir : Path
        Where it is extracted.
    digest : str
        SHA-256 of the file.
    """

    path: Path
    description: ModelDescription
    unzipdir: Path
    digest: str

    @property
    def model_identifier(self) -> str:
        return self.description.coSimulation.modelIdentifier


_OPENED: dict[tuple[str, int, int], FmuArchive] = {}


def unpack_dir() -> Path:
    """The folder that holds extracted FMUs (below the FMU cache)."""
    from ..fmus.native import default_cache_dir

    return default_cache_dir() / "unpacked"


def file_sha256(path: Path) -> str:
    """The SHA-256 of a file, read in blocks (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _extract(path: Path, digest: str, root: Path) -> Path:
    target = root / digest[:32]
    if (target / "modelDescription.xml").is_file():
        return target
    root.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{digest[:12]}-", dir=root))
    try:
        with zipfile.ZipFile(path) as zf:
            zf.extractall(staging)
        for binary in (staging / "binaries").rglob("*"):
            if binary.is_file():
                binary.chmod(0o755)
        try:
            os.rename(staging, target)
        except OSError:  # another process got there first: use its copy
            if not (target / "modelDescription.xml").is_file():
                raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return target


def _description(unzipdir: Path) -> ModelDescription:
    """The parsed ``modelDescription.xml`` of an extracted FMU, from its pickle if a
    run made one with this fmpy (the folder's name is the file's digest: its
    contents never change), else parsed and pickled for the next run."""
    kept = unzipdir.with_name(f"{unzipdir.name}.description-fmpy-{fmpy.__version__}.pickle")
    try:
        description = pickle.loads(kept.read_bytes())
        if isinstance(description, ModelDescription):
            return description
    except Exception:  # noqa: BLE001 - absent, partial or foreign: parse again
        pass
    description = read_model_description(str(unzipdir / "modelDescription.xml"))
    staging = kept.with_name(f".{kept.name}.{os.getpid()}")
    try:
        staging.write_bytes(pickle.dumps(description, protocol=pickle.HIGHEST_PROTOCOL))
        os.replace(staging, kept)  # atomic: a concurrent run reads all of it or none
    except OSError:  # a read-only cache: parse every time
        staging.unlink(missing_ok=True)
    return description


def open_fmu(path: Path | str, cache_root: Path | None = None) -> FmuArchive:
    """The archive at ``path``, extracted into the cache if it is not there yet.

    Parameters
    ----------
    path : Path or str
        An ``.fmu`` file.
    cache_root : Path, optional
        Folder of extracted FMUs (default :func:`unpack_dir`).

    Raises
    ------
    OSError
        If the file cannot be read or the cache cannot be written.
    zipfile.BadZipFile
        If it is not an FMU archive.
    """
    path = Path(path).resolve()
    stat = path.stat()
    key = (str(path), stat.st_mtime_ns, stat.st_size)
    archive = _OPENED.get(key)
    if archive is None:
        digest = file_sha256(path)
        unzipdir = _extract(path, digest, Path(cache_root) if cache_root else unpack_dir())
        description = _description(unzipdir)
        archive = FmuArchive(path, description, unzipdir, digest)
        _OPENED[key] = archive
    return archive
