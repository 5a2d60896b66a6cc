"""Issue 15's study: the loop at rest and its peaks against the hub-angle sensor.

Run: ``python studies/encoder_noise.py [--out DIR] [--plot FILE] [--workers N]``
(matplotlib from the ``study`` extra: ``pip install -e '.[study]'``).

For each observer kind (``luenberger``, ``kalman``), controller (CSMC, FSMC) and
plant (one and two modes), 1 ms, 5 s, from the paper's initial estimate, the
closed loop runs through flexlink's master with the encoder FMU between plant and
observer:

- an encoder of 12, 14, 16, 18 and 20 bits (``counts_per_revolution`` 2^bits, no
  noise);
- white noise of 1e-5, 3e-5, 1e-4, 3e-4 and 1e-3 rad (no counts; seed 0);
- the ideal sensor (no encoder instance).

The Kalman kind is told the sensor (its ``measurement_resolution`` and
``measurement_noise_std`` are bound from the encoder's parameters, as ``cosim run``
binds them); the Luenberger kind has no such parameters. (The sliding-mode kind
is left out: it diverges on an ideal sensor already.)

Per run: the torque and tip RMS at rest (after 3.5 s, the summary's
``rms_torque_at_rest`` and ``rms_tip_deflection_at_rest``), and the peak |tip| and
|torque| and the 2 % settling time as ratios to the same loop on true states with
an ideal sensor. Writes ``DIR/encoder_noise.csv`` (one row per run), prints the
tables the README shows, and draws ``FILE`` (PNG, matplotlib's Agg backend).
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

THETA_D = math.pi / 2
KINDS = ("luenberger", "kalman")
LOOPS = (("csmc", 1), ("csmc", 2), ("fsmc", 1), ("fsmc", 2))
BITS = (12, 14, 16, 18, 20)
NOISES = (1e-5, 3e-5, 1e-4, 3e-4, 1e-3)
COLUMNS = ("kind", "controller", "plant_modes", "sensor", "bits", "noise_std",
           "equivalent_std", "status", "rms_torque_at_rest", "rms_tip_deflection_at_rest",
           "max_abs_tip_deflection", "max_abs_torque", "settling_time", "tip_ratio",
           "torque_ratio", "settling_ratio")


def sensors() -> list[dict]:
    """The sensors of the study: ideal, encoders, white noise."""
    out = [{"sensor": "ideal", "bits": None, "noise_std": 0.0, "equivalent_std": 0.0}]
    for bits in BITS:
        q = 2 * math.pi / 2**bits
        out.append({"sensor": "encoder", "bits": bits, "noise_std": 0.0,
                    "equivalent_std": q / math.sqrt(12)})
    for noise in NOISES:
        out.append({"sensor": "white", "bits": None, "noise_std": noise,
                    "equivalent_std": noise})
    return out


def run_one(task: dict) -> dict:
    """One closed loop (a worker process): its summary metrics."""
    from flexlink.fmus.build import cached_fmu
    from flexlink.orchestrator.job import roles_of
    from flexlink.orchestrator.master import CoSimulation
    from flexlink.orchestrator.metrics import summarise
    from flexlink.orchestrator.parameter_sets import bind_set
    from flexlink.orchestrator.system import apply_parameter, preset

    sensor = task["sensor"]
    spec = preset(task["controller"], task["states"], task["plant_modes"], 1e-3, 5.0,
                  "ideal" if sensor == "ideal" else "encoder")
    if task["states"] == "observer":
        apply_parameter(spec, "observer", "kind", task["kind"])
    if sensor != "ideal":
        counts = 2 ** task["bits"] if sensor == "encoder" else 0
        apply_parameter(spec, "sensor", "counts_per_revolution", counts)
        apply_parameter(spec, "sensor", "noise_std", task["noise_std"])
    bind_set(spec, roles_of(spec), None)
    paths = {k: cached_fmu(k) for k in {i.fmu for i in spec.instances.values()}}
    result = CoSimulation(spec, paths).run()
    summary = summarise(result, roles_of(spec), THETA_D)
    return {**task, "status": result.status, **{k: summary[k] for k in (
        "rms_torque_at_rest", "rms_tip_deflection_at_rest", "max_abs_tip_deflection",
        "max_abs_torque", "settling_time")}}


def _ratio(value, reference):
    return None if value is None or not reference else value / reference


def study(workers: int) -> list[dict]:
    """Every run of the study, with the ratios to the true-state loops."""
    references = [{"kind": "true-states", "controller": c, "plant_modes": m, "states": "true",
                   **sensors()[0]} for c, m in LOOPS]
    tasks = [{"kind": kind, "controller": c, "plant_modes": m, "states": "observer", **s}
             for kind in KINDS for c, m in LOOPS for s in sensors()]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        done = list(pool.map(run_one, references + tasks))
    true = {(r["controller"], r["plant_modes"]): r for r in done[:len(references)]}
    rows = []
    for row in done[len(references):]:
        ref = true[row["controller"], row["plant_modes"]]
        row["tip_ratio"] = _ratio(row["max_abs_tip_deflection"], ref["max_abs_tip_deflection"])
        row["torque_ratio"] = _ratio(row["max_abs_torque"], ref["max_abs_torque"])
        row["settling_ratio"] = _ratio(row["settling_time"], ref["settling_time"])
        rows.append(row)
    return rows


def _label(row: dict) -> str:
    if row["sensor"] == "ideal":
        return "ideal"
    if row["sensor"] == "encoder":
        return f"{row['bits']}-bit"
    return f"white {row['noise_std']:g}"


def _cell(row: dict) -> str:
    if row["status"] != "complete":
        return "diverges"
    return (f"{row['rms_torque_at_rest']:.3g} / {row['rms_tip_deflection_at_rest'] * 1e3:.2g} / "
            f"{max(row['tip_ratio'], row['torque_ratio']):.2f}")


def tables(rows: list[dict]) -> str:
    """Markdown: per kind, a row per sensor, a column per loop (torque RMS [N m] / tip RMS
    [mm] at rest / peak ratio)."""
    out = []
    for kind in KINDS:
        out += [f"**{kind}** (torque RMS at rest [N m] / tip RMS at rest [mm] / max of the "
                "peak ratios)", "",
                "| sensor | " + " | ".join(f"{c.upper()}, {m} mode{'s' if m > 1 else ''}"
                                          for c, m in LOOPS) + " |",
                "| --- |" + " --- |" * len(LOOPS)]
        for sensor in sensors():
            cells = []
            for c, m in LOOPS:
                [row] = [r for r in rows if r["kind"] == kind and r["controller"] == c
                         and r["plant_modes"] == m and _label(r) == _label(sensor)]
                cells.append(_cell(row))
            out.append(f"| {_label(sensor)} | " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out)


def plot(rows: list[dict], path: Path) -> None:
    """Torque RMS, tip RMS and peak-torque ratio against the sensor's equivalent noise
    (encoders: q / sqrt(12)), encoders and white noise side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = (("rms_torque_at_rest", 1.0, "torque RMS at rest [N m]"),
               ("rms_tip_deflection_at_rest", 1e3, "tip RMS at rest [mm]"),
               ("peak_ratio", 1.0, "peak ratio to the true-state loop"))
    fig, axes = plt.subplots(len(metrics), 2, figsize=(11, 11), sharex="col")
    colours = {"luenberger": "tab:red", "kalman": "tab:blue"}
    styles = {("csmc", 1): ":", ("csmc", 2): "-.", ("fsmc", 1): "--", ("fsmc", 2): "-"}
    for col, (kind_of_sensor, title) in enumerate((("encoder", "encoder (no noise)"),
                                                   ("white", "white noise (no counts)"))):
        for row_i, (key, scale, ylabel) in enumerate(metrics):
            ax = axes[row_i, col]
            for kind in KINDS:
                for loop in LOOPS:
                    pts = sorted((r for r in rows if r["kind"] == kind and r["sensor"] ==
                                  kind_of_sensor and (r["controller"], r["plant_modes"]) == loop),
                                 key=lambda r: r["equivalent_std"])
                    xs, ys = [], []
                    for r in pts:
                        if r["status"] != "complete":
                            continue
                        value = (max(r["tip_ratio"], r["torque_ratio"]) if key == "peak_ratio"
                                 else r[key] * scale)
                        xs.append(r["equivalent_std"])
                        ys.append(value)
                    ax.plot(xs, ys, styles[loop], marker="o", markersize=3,
                            color=colours[kind],
                            label=f"{kind}, {loop[0]}, {loop[1]} mode{'s' if loop[1] > 1 else ''}")
            ax.set_xscale("log")
            ax.set_yscale("log" if key != "peak_ratio" else "linear")
            ax.grid(True, which="both", alpha=0.3)
            if row_i == 0:
                ax.set_title(title)
            if col == 0:
                ax.set_ylabel(ylabel)
            if row_i == len(metrics) - 1:
                ax.set_xlabel("resolution (rounding error std q / sqrt(12))" if col == 0
                              else "noise std [rad]")
            if col == 0 and row_i == 0:
                ax.legend(fontsize=7, ncol=2)
    encoder_ticks = [2 * math.pi / 2**b / math.sqrt(12) for b in BITS]
    for ax in axes[:, 0]:
        ax.set_xticks(encoder_ticks, [f"{b} bit" for b in BITS])
        ax.minorticks_off()
    fig.suptitle("flexlink, issue 15: the loop at rest and its peaks against the hub-angle "
                 "sensor (1 ms, 5 s, paper's initial estimate)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/encoder-study"))
    parser.add_argument("--plot", type=Path, default=Path(__file__).with_suffix(".png"))
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    rows = study(args.workers)
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "encoder_noise.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=COLUMNS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    print(tables(rows))
    plot(rows, args.plot)
    print(f"results in {args.out / 'encoder_noise.csv'}, plot in {args.plot}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
