# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # flexlink in a notebook
#
# The Python API runs the same closed loop as `flexlink cosim run`, with the
# command's options as keyword arguments. This script is a notebook in the
# jupytext "percent" format: open it in Jupyter (with jupytext installed), or run
# it as it is with `python notebook.py`.
#
# The first run on a machine builds the FMUs (10-20 s); later runs reuse them.

# %%
import flexlink

result = flexlink.simulate()  # the paper's loop: FSMC on the observer, 2 modes, 5 s at 1 ms
print(result.status, result.summary["settling_time"], "s to settle")

# %% [markdown]
# ## What ran
#
# The summary is what `summary.json` holds: the metrics, how the run ended, what
# ran, and the parameters an option set without being named.

# %%
summary = result.summary
print({key: summary[key] for key in ("controller", "states", "plant_modes", "sensor",
                                     "observer_kind", "master", "step")})
for binding in summary["implicit_parameters"]:
    print(binding["parameter"], "=", binding["value"], "from", binding["bound_by"])

# %% [markdown]
# ## The signals as a DataFrame
#
# One row per communication point, indexed by time [s], one column per
# `instance.variable` in SI units (the columns of `results.csv`).

# %%
frame = result.to_pandas()
print(frame[["plant.theta", "plant.tip_deflection", "controller.tau"]].describe())

# %%
at_rest = frame.loc[frame.index > 3.5, "controller.tau"]  # the summary's window: t > 3.5 s
print(f"torque RMS at rest: {(at_rest ** 2).mean() ** 0.5:.3f} N m "
      f"(the summary: {summary['rms_torque_at_rest']:.3f} N m)")

# %% [markdown]
# ## The main signals
#
# `plot()` returns a matplotlib figure (hub angle with the set-point and its 2 %
# band, tip deflection, torque); a notebook shows it as the cell's value.

# %%
figure = result.plot()
figure  # noqa: B018 - a notebook shows the value a cell ends with

# %% [markdown]
# ## Another loop, and a run that is too short to tell
#
# The options combine as on the command line. A run that ends before the arm can
# be at rest has no settling time, and says why.

# %%
short = flexlink.simulate(controller="csmc", states="true", stop=0.5)
print(short.summary["settling_time"], "-", short.summary["settling"])

# %% [markdown]
# ## A mistake is a ValueError naming the argument
#
# The step sets the observer's design step, which has a range: the error names
# `step`, the value and the range.

# %%
try:
    flexlink.simulate(step=0.01)
except ValueError as error:
    print(error)

# %% [markdown]
# ## A sweep
#
# `flexlink.sweep` runs a grid of points on a local Dask cluster and returns one
# row per point.

# %%
points = flexlink.sweep({"controller": ["csmc", "fsmc"]}, states="true", stop=1.0, workers=1)
print(points[["controller", "status", "max_abs_torque", "max_abs_tip_deflection"]])
