"""``flexlink plot`` and the panels behind it (and behind Figs. 2-14)."""

from __future__ import annotations

import csv
import math
import shutil

import numpy as np
import pytest
from click.testing import CliRunner
from flexlink.fmus.controllers import fuzzy
from matplotlib.image import imread

from flexlink.cli import main
from flexlink.paper.cases import PAPER_CASES
from flexlink.paper.claims import convergence_time
from flexlink.paper.figures import build_figures
from flexlink.paper.panels import SOLID, TIP_DEFLECTION, Curve, draw_quantity, new_figure
from flexlink.paper.run_data import load_run

from .conftest import run_folder

PANELS = ["hub_angle", "tip_deflection", "torque", "q21_estimate", "theta_dot_estimate",
          "q21_dot_estimate"]


def _column(path, name):
    with open(path) as fh:
        rows = list(csv.reader(fh))
    return np.array([float(r[rows[0].index(name)]) for r in rows[1:]])


def test_plot_writes_every_panel_of_a_run_folder(paper_out, tmp_path):
    out, _ = paper_out
    run = run_folder(out, "csmc-observer-2mode")
    result = CliRunner().invoke(main, ["plot", str(run), "--out", str(tmp_path / "plots")])
    assert result.exit_code == 0, result.output
    written = sorted(p.stem for p in (tmp_path / "plots").glob("*.png"))
    assert written == sorted(PANELS)
    assert result.output.split() == [str(tmp_path / "plots" / f"{p}.png") for p in PANELS]
    for name in PANELS:
        image = imread(tmp_path / "plots" / f"{name}.png")
        assert image.shape[0] > 300 and image.shape[1] > 600
        assert image[..., :3].std() > 0.05  # not a blank canvas


def test_plot_defaults_to_a_folder_beside_the_run(paper_out, tmp_path):
    out, _ = paper_out
    run = tmp_path / "run"
    shutil.copytree(run_folder(out, "fsmc-true-1mode"), run)
    before = sorted(p.name for p in run.iterdir())
    result = CliRunner().invoke(main, ["plot", str(run)])
    assert result.exit_code == 0, result.output
    plots = tmp_path / "run-plots"
    assert sorted(p.stem for p in plots.glob("*.png")) == sorted(PANELS)
    assert result.output.split() == [str(plots / f"{p}.png") for p in PANELS]
    assert sorted(p.name for p in run.iterdir()) == before  # the run folder is untouched


def test_a_panel_shows_the_runs_signal_in_the_labelled_unit(paper_out):
    out, _ = paper_out
    folder = run_folder(out, "fsmc-true-2mode")
    run = load_run(folder)
    fig, axes = new_figure()
    draw_quantity(axes[0, 0], TIP_DEFLECTION, [Curve(run, "run", SOLID)])
    line = axes[0, 0].get_lines()[0]
    assert axes[0, 0].get_ylabel() == "tip deflection $W(L,t)$ [mm]"
    assert axes[0, 0].get_xlabel() == "time [s]"
    np.testing.assert_array_equal(line.get_xdata(), _column(folder / "results.csv", "time"))
    np.testing.assert_array_equal(line.get_ydata(),
                                  1e3 * _column(folder / "results.csv", "plant.tip_deflection"))
    peak = np.max(np.abs(line.get_ydata()))
    assert peak == pytest.approx(1e3 * run.summary["max_abs_tip_deflection"], rel=1e-12)


@pytest.fixture(scope="module")
def figures(paper_out):
    out, _ = paper_out
    return build_figures({case: load_run(run_folder(out, case.name)) for case in PAPER_CASES})


def test_every_paper_figure_has_labelled_axes_with_units(figures):
    assert sorted(figures) == list(range(2, 15))
    for number, fig in figures.items():
        axes = [a for a in fig.axes if a.get_visible()]
        assert axes, number
        for ax in axes:
            assert ax.get_xlabel().endswith("]") and ax.get_ylabel().endswith("]"), (
                number, ax.get_xlabel(), ax.get_ylabel())
            assert ax.get_lines(), number
    # Figs. 9-14: (a) CSMC and (b) FSMC, each with and without the observer
    for number in range(9, 15):
        titles = [a.get_title() for a in figures[number].axes]
        assert titles == ["(a) CSMC", "(b) FSMC"]
        for ax in figures[number].axes:
            labels = [line.get_label() for line in ax.get_lines()]
            assert labels[:2] == ["without the observer (true states)", "with the observer"]


def test_membership_figures_draw_the_implemented_sets(figures):
    # Fig. 2 (b): the two output triangles are the FSMC's defaults
    lines = figures[2].axes[1].get_lines()
    assert [tuple(line.get_xdata()) for line in lines[:2]] == [fuzzy.ETA_SMALL, fuzzy.ETA_LARGE]
    # (c): the crisp output is the implemented FIS's centroid
    crisp = figures[2].axes[2].get_lines()[0]
    fis = fuzzy.default_eta_fis()
    for x, y in list(zip(crisp.get_xdata(), crisp.get_ydata(), strict=True))[::400]:
        assert y == fis(x)
    # (a): the five input grades sum to one where they are drawn (Ruspini partition)
    grades = np.array([line.get_ydata() for line in figures[2].axes[0].get_lines()[:5]])
    assert np.allclose(np.nansum(grades, axis=0), 1.0)


def test_plot_of_a_folder_without_results_exits_2(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    result = CliRunner().invoke(main, ["plot", str(empty)])
    assert result.exit_code == 2
    assert f"RUN_DIR {str(empty)!r}: no results.csv there" in result.output
    assert not (empty / "plots").exists() and not (tmp_path / "empty-plots").exists()

    headers_only = tmp_path / "stopped"
    headers_only.mkdir()
    (headers_only / "results.csv").write_text('"time","plant.theta"\n')
    result = CliRunner().invoke(main, ["plot", str(headers_only)])
    assert result.exit_code == 2 and "holds no communication point" in result.output

    result = CliRunner().invoke(main, ["plot", str(tmp_path / "nowhere")])
    assert result.exit_code == 2 and "not a folder" in result.output


def test_plot_of_a_foreign_csv_exits_2(tmp_path):
    (tmp_path / "results.csv").write_text("a,b\n1,2\n")
    result = CliRunner().invoke(main, ["plot", str(tmp_path)])
    assert result.exit_code == 2 and 'the first column must be "time"' in result.output


def test_convergence_time_of_an_exponential_decay():
    # |e| = exp(-t / tau) stays below 2 % of its start from t = tau ln 50 on
    tau, step = 4e-3, 1e-5
    t = np.arange(0, 0.1, step)
    assert convergence_time(t, np.exp(-t / tau), 0.02) == pytest.approx(
        tau * math.log(50), abs=step)
    assert convergence_time(t, np.r_[np.exp(-t[:-1] / tau), 1.0], 0.02) is None
    assert convergence_time(t, np.zeros_like(t), 0.02) == 0.0
