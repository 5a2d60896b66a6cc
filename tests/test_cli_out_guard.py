"""``--out`` of ``cosim run`` and ``sweep`` never replaces a folder flexlink did not write.

Each refusal is exit 2 before anything runs, names the folder and what is in it, and
leaves every file (and the folder's parent) as it was.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from flexlink.orchestrator.errors import ConfigError
from flexlink.orchestrator.run_folder import MANIFEST
from flexlink.orchestrator.sweep.output import PointRow, SweepFolder

FLEXLINK = [sys.executable, "-m", "flexlink"]


def _flexlink(fmu_cache, cwd, *args, timeout=300):
    return subprocess.run([*FLEXLINK, *args], capture_output=True, text=True, cwd=cwd,
                          env={**os.environ, "FLEXLINK_CACHE": str(fmu_cache)},
                          timeout=timeout)


def _snapshot(root: Path) -> dict[str, bytes | None]:
    """Every entry below ``root`` with its bytes (None for a folder)."""
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None)
            for p in sorted(root.rglob("*"))}


def _users_folder(root: Path) -> Path:
    docs = root / "docs"
    (docs / "notes").mkdir(parents=True)
    (docs / "thesis.tex").write_text("\\chapter{Results}\n")
    (docs / "notes" / "todo.txt").write_text("write chapter 2\n")
    return docs


@pytest.mark.parametrize("command", [
    ["cosim", "run", "--stop", "0.05", "--rerun", "off"],
    ["sweep", "--grid", "controller.F3=7.5,12.5", "--stop", "0.05"],
], ids=["cosim-run", "sweep"])
@pytest.mark.parametrize("out", ["docs", ".", "", "docs/notes/.."], ids=repr)
def test_a_folder_of_the_users_files_is_exit_2_and_untouched(fmu_cache, tmp_path, command,
                                                             out):
    _users_folder(tmp_path)
    cwd = tmp_path / "docs" if out in (".", "") else tmp_path
    before = _snapshot(tmp_path)
    result = _flexlink(fmu_cache, cwd, *command, "--out", out)
    assert result.returncode == 2, result.stderr
    assert "the folder holds files flexlink did not write (notes/, thesis.tex)" in result.stderr
    shown = "." if out == "" else out  # click gives '' as '.'
    assert f"--out {shown!r} ({str(tmp_path / 'docs')!r})" in result.stderr
    assert "Traceback" not in result.stderr
    assert _snapshot(tmp_path) == before  # not a file added, removed or changed


def test_a_run_replaces_its_own_folder_and_leaves_the_plots_beside_it(fmu_cache, tmp_path):
    out = tmp_path / "latest"
    first = _flexlink(fmu_cache, tmp_path, "cosim", "run", "--stop", "0.05", "--rerun", "off",
                      "--out", str(out))
    assert first.returncode == 0, first.stderr
    manifest = json.loads((out / MANIFEST).read_text())["entries"]
    assert sorted(manifest) == sorted(p.name for p in out.iterdir() if p.name != MANIFEST)
    plotted = _flexlink(fmu_cache, tmp_path, "plot", str(out))
    assert plotted.returncode == 0, plotted.stderr
    plots = _snapshot(tmp_path / "latest-plots")
    assert any(name.endswith(".png") for name in plots)
    second = _flexlink(fmu_cache, tmp_path, "cosim", "run", "--stop", "0.1", "--rerun", "off",
                       "--out", str(out))
    assert second.returncode == 0, second.stderr
    assert json.loads((out / "summary.json").read_text())["final_time"] == pytest.approx(0.1)
    assert _snapshot(tmp_path / "latest-plots") == plots


def test_plots_drawn_into_a_run_folder_stop_the_next_run_into_it(fmu_cache, tmp_path):
    out = tmp_path / "latest"
    assert _flexlink(fmu_cache, tmp_path, "cosim", "run", "--stop", "0.05", "--rerun", "off",
                     "--out", str(out)).returncode == 0
    assert _flexlink(fmu_cache, tmp_path, "plot", str(out), "--out",
                     str(out / "plots")).returncode == 0
    before = _snapshot(out)
    result = _flexlink(fmu_cache, tmp_path, "cosim", "run", "--stop", "0.05", "--rerun", "off",
                       "--out", str(out))
    assert result.returncode == 2
    assert "(plots/)" in result.stderr
    assert _snapshot(out) == before


def test_a_link_as_out_is_followed_the_link_stays(fmu_cache, tmp_path):
    target = tmp_path / "disk" / "run"
    link = tmp_path / "latest"
    target.parent.mkdir()
    link.symlink_to(target, target_is_directory=True)
    for stop in ("0.05", "0.1"):
        result = _flexlink(fmu_cache, tmp_path, "cosim", "run", "--stop", stop, "--rerun", "off",
                           "--out", "latest")
        assert result.returncode == 0, result.stderr
        assert link.is_symlink()
        summary = json.loads((target / "summary.json").read_text())
        assert summary["final_time"] == pytest.approx(float(stop))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["disk", "latest"]
    assert sorted(p.name for p in target.parent.iterdir()) == [".run.lock", "run"]


def test_a_refused_resume_keeps_a_killed_sweeps_rows(tmp_path):
    out = tmp_path / "sweep"
    first = SweepFolder(out, ["controller.F3"], "a" * 64)
    first.open()
    first.commit({"status": "complete"})
    first.release()
    # a sweep of another spec killed before its swap: its staging folder is debris
    killed = SweepFolder(out, ["controller.F3"], "b" * 64)
    killed.open()
    killed.add(PointRow(index=0, values={"controller.F3": 7.5}, metrics={},
                        status="complete", error="", wall_time=1.0, worker=""))
    killed._fh.close()
    killed.release()
    debris = killed.staging
    before = _snapshot(tmp_path)
    with pytest.raises(ConfigError, match="holds another sweep"):
        SweepFolder(out, ["controller.F3"], "b" * 64).open(resume=True)
    assert _snapshot(tmp_path) == before and debris.is_dir()


def test_two_runs_into_one_folder_from_one_process(fmu_cache, tmp_path, monkeypatch):
    """The sweep workers and ``flexlink paper`` run many jobs in one process."""
    from click.testing import CliRunner

    from flexlink.cli import main

    monkeypatch.setenv("FLEXLINK_CACHE", str(fmu_cache))
    out = tmp_path / "same"
    for stop in ("0.05", "0.1"):
        result = CliRunner().invoke(main, ["cosim", "run", "--out", str(out), "--stop", stop,
                                           "--rerun", "off", "--json"])
        assert result.exit_code == 0, result.output
        assert json.loads((out / "summary.json").read_text())["stop"] == float(stop)
    assert sorted(p.name for p in tmp_path.iterdir()) == [".same.lock", "same"]
