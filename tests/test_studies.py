"""The studies shipped in studies/ are valid sweeps: every point passes the checks
``flexlink sweep`` makes before running (so a change of a parameter's range or of the
observer's step bound cannot silently break one), with the points the README tabulates."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from flexlink.cli import main

STUDIES = Path(__file__).resolve().parents[1] / "studies"
#: Points of each study: the 8 loops x steps, 2 controllers x 2 state sources x values.
POINTS = {"step_limit_gauss_seidel": 8 * 9, "step_limit_jacobi": 8 * 8,
          "payload_mass": 4 * 7, "youngs_modulus": 4 * 5,
          "encoder_resolution": 2 * 4 * 5, "encoder_white_noise": 2 * 4 * 5,
          "robustness": 4 * 5 * 4}


@pytest.mark.parametrize("study", sorted(POINTS))
def test_a_study_is_a_valid_sweep(study, fmu_cache, monkeypatch, tmp_path):
    monkeypatch.setenv("FLEXLINK_CACHE", str(fmu_cache))
    result = CliRunner().invoke(main, ["sweep", "--config", str(STUDIES / f"{study}.toml"),
                                       "--dry-run", "--out", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    assert result.output.splitlines()[-1] == f"{POINTS[study]} points checked; nothing run"
    assert not (tmp_path / "out").exists()


def test_every_study_is_listed():
    assert sorted(p.stem for p in STUDIES.glob("*.toml")) == sorted(POINTS)


def test_a_run_folders_config_is_a_sweepable_system(fmu_cache, monkeypatch, tmp_path):
    """``--config`` may be any system file (a run's config.toml): its instances'
    parameters are the axes; the preset-only names are refused."""
    from flexlink.orchestrator.system import preset

    monkeypatch.setenv("FLEXLINK_CACHE", str(fmu_cache))
    config = tmp_path / "config.toml"
    config.write_text(preset("csmc", "true", 1, stop=0.5).to_toml())
    runner = CliRunner()
    result = runner.invoke(main, ["sweep", "--config", str(config), "--grid",
                                  "plant.payload_mass=3,4", "--dry-run"])
    assert result.exit_code == 0, result.output
    assert result.output.splitlines() == [
        "0: plant.payload_mass=3 (501 communication points)",
        "1: plant.payload_mass=4 (501 communication points)",
        "2 points checked; nothing run"]
    result = runner.invoke(main, ["sweep", "--config", str(config), "--grid",
                                  "controller=csmc,fsmc", "--dry-run"])
    assert result.exit_code == 2
    assert "--grid controller: only for a preset" in result.output

