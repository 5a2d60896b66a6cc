"""The run folder as a unit: swap, abandon, lock, debris."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from flexlink.orchestrator.errors import ConfigError
from flexlink.orchestrator.run_folder import (
    MANIFEST,
    FolderBusyError,
    ForeignFolderError,
    RunFolder,
    foreign_entries,
)


def _write(folder, **files):
    for name, text in files.items():
        (folder / name).write_text(text)


def _listing(folder):
    """The run's own files (the manifest aside)."""
    return sorted(p.name for p in folder.iterdir() if p.name != MANIFEST)


def test_first_run_creates_the_folder(tmp_path):
    folder = RunFolder(tmp_path / "runs" / "latest")
    staging = folder.acquire()
    assert staging.parent == tmp_path / "runs" and staging.name.startswith(".latest.partial-")
    _write(staging, **{"summary.json": "new"})
    folder.commit()
    folder.release()
    assert (tmp_path / "runs" / "latest" / "summary.json").read_text() == "new"
    assert not staging.exists()


def test_commit_replaces_every_file_of_the_previous_run(tmp_path):
    out = tmp_path / "d"
    out.mkdir()
    _write(out, **{"summary.json": "old", "run.rrd": "old rrd"})
    folder = RunFolder(out)
    staging = folder.acquire()
    _write(staging, **{"summary.json": "new"})
    assert (out / "summary.json").read_text() == "old"  # untouched until the commit
    folder.commit()
    folder.release()
    assert _listing(out) == ["summary.json"]
    assert (out / "summary.json").read_text() == "new"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".d.partial")] == []


def test_abandon_keeps_the_previous_run(tmp_path):
    out = tmp_path / "d"
    out.mkdir()
    _write(out, **{"summary.json": "old"})
    folder = RunFolder(out)
    staging = folder.acquire()
    _write(staging, **{"results.csv": "half"})
    folder.abandon()
    folder.release()
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]
    assert not staging.exists()


def test_a_second_run_into_a_locked_folder_is_refused_naming_the_holder(tmp_path):
    out = tmp_path / "d"
    holder = subprocess.Popen(
        [sys.executable, "-c",
         "import sys, time; from flexlink.orchestrator.run_folder import RunFolder;"
         f"RunFolder({str(out)!r}).acquire(); print('locked', flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(FolderBusyError) as err:
            RunFolder(out).acquire()
        assert f"another flexlink run (process {holder.pid}) is writing into it" in str(err.value)
        assert isinstance(err.value, ConfigError)
    finally:
        holder.kill()
        holder.wait()
    # the lock dies with its process; the killed run's staging folder is debris
    debris = list(tmp_path.glob(".d.partial-*"))
    assert debris
    folder = RunFolder(out)
    staging = folder.acquire()
    assert [p for p in tmp_path.glob(".d.partial-*")] == [staging]
    folder.abandon()
    folder.release()


def test_a_file_cannot_be_a_run_folder(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(ConfigError, match="exists and is not a folder"):
        RunFolder(tmp_path / "f")
    with pytest.raises(OSError):
        RunFolder(tmp_path / "f" / "below").acquire()


def test_commit_without_renameat2_falls_back_to_two_renames(tmp_path, monkeypatch):
    from flexlink.orchestrator import run_folder

    monkeypatch.setattr(run_folder, "_exchange", lambda a, b: False)
    out = tmp_path / "d"
    out.mkdir()
    _write(out, **{"summary.json": "old"})
    folder = RunFolder(out)
    _write(folder.acquire(), **{"results.csv": "new"})
    folder.commit()
    folder.release()
    assert sorted(os.listdir(out)) == sorted([MANIFEST, "results.csv"])
    assert sorted(p.name for p in tmp_path.iterdir()) == [".d.lock", "d"]


def _commit(out, **files):
    folder = RunFolder(out)
    staging = folder.acquire()
    for name, text in files.items():
        (staging / name).parent.mkdir(parents=True, exist_ok=True)
        (staging / name).write_text(text)
    folder.commit()
    folder.release()


def test_a_folder_of_the_users_files_is_refused_and_left_as_it_was(tmp_path):
    docs = tmp_path / "docs"
    (docs / "notes").mkdir(parents=True)
    _write(docs, **{"thesis.tex": "chapter 1"})
    _write(docs / "notes", **{"a.txt": "a"})
    with pytest.raises(ForeignFolderError) as err:
        RunFolder(docs)
    message = str(err.value)
    assert f"--out {str(docs)!r}" in message and "notes/, thesis.tex" in message
    assert isinstance(err.value, ValueError)
    assert (docs / "thesis.tex").read_text() == "chapter 1"
    assert (docs / "notes" / "a.txt").read_text() == "a"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["docs"]  # no lock, no debris


def test_the_working_folder_and_its_parent_are_refused(tmp_path, monkeypatch):
    work = tmp_path / "work"
    work.mkdir()
    _write(work, **{"keep.txt": "mine"})
    monkeypatch.chdir(work)
    for out in (".", "", ".."):
        with pytest.raises(ForeignFolderError, match="flexlink did not write"):
            RunFolder(out)
    assert (work / "keep.txt").read_text() == "mine"


def test_a_refusal_names_a_few_entries_and_counts_the_rest(tmp_path):
    out = tmp_path / "many"
    out.mkdir()
    for i in range(12):
        (out / f"f{i:02d}").write_text("x")
    with pytest.raises(ForeignFolderError, match=r"f00, f01, f02, f03, f04 and 7 more"):
        RunFolder(out)


def test_a_folder_flexlink_wrote_is_replaced_again_and_again(tmp_path):
    out = tmp_path / "run"
    _commit(out, **{"summary.json": "1", "runs/point-0000/results.csv": "r"})
    assert foreign_entries(out) == []
    _commit(out, **{"summary.json": "2"})
    assert _listing(out) == ["summary.json"] and (out / "summary.json").read_text() == "2"


def test_a_file_added_to_a_run_folder_afterwards_makes_it_foreign(tmp_path):
    out = tmp_path / "run"
    _commit(out, **{"summary.json": "1", "runs/point-0000/results.csv": "r"})
    (out / "plots").mkdir()
    (out / "plots" / "hub_angle.png").write_text("png")
    (out / "runs" / "point-0000" / "my-note.txt").write_text("n")
    assert foreign_entries(out) == ["plots/", "runs/point-0000/my-note.txt"]
    with pytest.raises(ForeignFolderError, match=r"\(plots/, runs/point-0000/my-note.txt\)"):
        RunFolder(out)
    assert (out / "plots" / "hub_angle.png").read_text() == "png"


def test_a_run_folder_written_before_the_manifest_is_recognised(tmp_path):
    out = tmp_path / "old-run"
    out.mkdir()
    _write(out, **{"summary.json": "{}", "results.csv": "t", "config.toml": "", "run.rrd": ""})
    assert foreign_entries(out) == []
    _write(out, **{"thesis.tex": "x"})
    assert foreign_entries(out) == ["config.toml", "results.csv", "run.rrd", "summary.json",
                                    "thesis.tex"]


def test_an_unreadable_manifest_is_refused(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / MANIFEST).write_text("not json")
    with pytest.raises(ForeignFolderError, match=MANIFEST):
        RunFolder(out)


def test_a_link_as_out_is_followed_and_stays_a_link(tmp_path):
    target = tmp_path / "real"
    link = tmp_path / "link"
    link.symlink_to(target, target_is_directory=True)
    for text in ("1", "2"):
        folder = RunFolder(link)
        staging = folder.acquire()
        assert staging.parent == tmp_path and staging.name.startswith(".real.partial-")
        _write(staging, **{"summary.json": text})
        folder.commit()
        folder.release()
        assert link.is_symlink() and (target / "summary.json").read_text() == text
    assert sorted(p.name for p in tmp_path.iterdir()) == [".real.lock", "link", "real"]


def test_a_link_to_a_folder_of_the_users_files_is_refused_naming_both(tmp_path):
    target = tmp_path / "docs"
    target.mkdir()
    _write(target, **{"thesis.tex": "x"})
    (tmp_path / "link").symlink_to(target)
    with pytest.raises(ForeignFolderError) as err:
        RunFolder(tmp_path / "link")
    assert f"(a link to {str(target)!r})" in str(err.value)
    assert (tmp_path / "link").is_symlink()
