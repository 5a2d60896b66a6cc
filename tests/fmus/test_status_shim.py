"""What a non-Python (C) host sees: the FMUs load the Python they were built with.

A small C program loads the FMU's binary with dlopen, as libcosim, fmuCheck or any C
master does, and calls fmi2Instantiate with a logger, with no LD_PRELOAD and no
PYTHONPATH. The FMU's binary loads the libpython recorded in the FMU (or the one
FLEXLINK_LIBPYTHON names) and puts the recorded site-packages after the host's
PYTHONPATH, so every FMU runs as through fmpy. When no libpython loads, or numpy
cannot be imported, it logs (fmi2Fatal) what it tried and what to set, and
instantiate returns NULL.
"""

from __future__ import annotations

import ctypes.util
import os
import shutil
import subprocess
from pathlib import Path

import pytest
from flexlink.fmus.native import PYTHON_RECORD
from flexlink.orchestrator.archive import open_fmu

from flexlink.export import HOST_ENVIRONMENT_TEMPLATE, host_environment
from flexlink.export.host import LIBPYTHON_VARIABLE

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="needs a C compiler")

_HOST = r"""
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    va_list args;
    va_start(args, message);
    printf("[%d] ", (int)status);
    vprintf(message, args);
    printf("\n");
    va_end(args);
}

/* host BINARY GUID RESOURCES [INPUT_VR VALUE OUTPUT_VR STEPS] */
int main(int argc, char** argv) {
    void* lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { printf("dlopen failed: %s\n", dlerror()); return 2; }
#define GET(name) name##TYPE* name = (name##TYPE*)dlsym(lib, #name)
    GET(fmi2Instantiate); GET(fmi2SetupExperiment); GET(fmi2EnterInitializationMode);
    GET(fmi2ExitInitializationMode); GET(fmi2SetReal); GET(fmi2GetReal); GET(fmi2DoStep);
    GET(fmi2Terminate); GET(fmi2FreeInstance);
    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate("host", fmi2CoSimulation, argv[2], argv[3], &callbacks,
                                      fmi2False, fmi2False);
    if (!c) { printf("fmi2Instantiate returned NULL\n"); return 1; }
    const char* path = getenv("PYTHONPATH");
    printf("PYTHONPATH after instantiation: %s\n", path ? path : "(unset)");
    const char* home = getenv("PYTHONHOME");
    printf("PYTHONHOME after instantiation: %s\n", home ? home : "(unset)");
    if (argc == 8) {
        fmi2ValueReference in = atoi(argv[4]), out = atoi(argv[6]);
        fmi2Real u = atof(argv[5]), y = 0.0;
        int steps = atoi(argv[7]), k, bad = 0;
        bad |= fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0);
        bad |= fmi2EnterInitializationMode(c);
        bad |= fmi2ExitInitializationMode(c);
        for (k = 0; k < steps; k++) {
            bad |= fmi2SetReal(c, &in, 1, &u);
            bad |= fmi2DoStep(c, k * 1e-3, 1e-3, fmi2True);
        }
        bad |= fmi2GetReal(c, &out, 1, &y);
        printf("output %.17g status %d\n", y, bad);
        fmi2Terminate(c);
    }
    fmi2FreeInstance(c);
    return 0;
}
"""


def _compile_host(folder: Path, source: str, *libraries: str) -> Path:
    """``source`` compiled against fmpy's FMI 2.0 headers into ``folder/host``."""
    import fmpy

    (folder / "host.c").write_text(source)
    headers = Path(fmpy.__file__).parent / "c-code"
    subprocess.run(["cc", "-O1", "-I", str(headers), "-o", str(folder / "host"),
                    str(folder / "host.c"), *libraries], check=True, capture_output=True)
    return folder / "host"


def _plant_vrs(descriptions) -> tuple[int, int]:
    """The plant's ``tau`` and ``theta`` value references."""
    variables = {v.name: v for v in descriptions["plant"].modelVariables}
    return variables["tau"].valueReference, variables["theta"].valueReference


@pytest.fixture(scope="module")
def c_host(tmp_path_factory) -> Path:
    return _compile_host(tmp_path_factory.mktemp("c-host"), _HOST, "-ldl")


def _bare_env(**extra: str) -> dict[str, str]:
    """The environment of a C host started with no line about Python (plus ``extra``)."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("LD_PRELOAD", "PYTHONPATH", LIBPYTHON_VARIABLE)}
    return {**env, **extra}


def _host_env(pythonpath_first: Path | None = None) -> dict[str, str]:
    """The bare environment with the lines ``flexlink export --host-env`` prints."""
    env = _bare_env()
    for line in host_environment():
        name, _, value = line.removeprefix("export ").partition("=")
        env[name] = value
    if pythonpath_first is not None:
        env["PYTHONPATH"] = f"{pythonpath_first}:{env['PYTHONPATH']}"
    return env


def _run_unpacked(c_host: Path, folder: Path, guid: str, model: str, env: dict[str, str],
                  *extra: str):
    binary = folder / "binaries" / "linux64" / f"{model}.so"
    return subprocess.run([str(c_host), str(binary), guid, (folder / "resources").as_uri(),
                           *extra], env=env, capture_output=True, text=True, timeout=120)


def _run(c_host: Path, fmu: Path, env: dict[str, str], *extra: str):
    archive = open_fmu(fmu)
    return _run_unpacked(c_host, Path(archive.unzipdir), archive.description.guid,
                         archive.model_identifier, env, *extra)


def _output(proc) -> tuple[float, int]:
    """The C host's output value and the OR of its calls' statuses."""
    assert proc.returncode == 0, proc.stdout + proc.stderr
    words = proc.stdout.split()
    return float(words[words.index("output") + 1]), int(words[-1])


def _through_fmpy(fmu: Path, key: str, input_vr: int, value: float, output_vr: int,
                  steps: int) -> float:
    """What the same calls give in this Python process (fmpy, libpython already loaded)."""
    from flexlink.orchestrator.fmi import FmuInstance

    instance = FmuInstance(key, open_fmu(fmu))
    try:
        instance.setup(0.0, 1.0)
        instance.enter_initialization_mode()
        instance.exit_initialization_mode()
        for k in range(steps):
            instance.slave.setReal([input_vr], [value])
            instance.step(k * 1e-3, 1e-3)
        return instance.slave.getReal([output_vr])[0]
    finally:
        instance.free()


def _fatal(proc) -> str:
    """The last fmi2Fatal message of a run whose fmi2Instantiate returned NULL."""
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert proc.stdout.endswith("fmi2Instantiate returned NULL\n")
    return [x for x in proc.stdout.splitlines() if x.startswith("[4] ")][-1]


def _placeholders() -> list[str]:
    return [line.removeprefix("export ") for line in HOST_ENVIRONMENT_TEMPLATE]


#: Per FMU: the input driven, its value, the output read after 20 steps of 1 ms.
_DRIVEN = {
    "plant": ("tau", 1.0, "theta"),
    "csmc": ("theta", 0.1, "tau"),
    "fsmc": ("theta", 0.1, "tau"),
    "observer": ("theta", 0.1, "theta_hat"),
    "encoder": ("theta", 0.1, "theta_measured"),
}


@pytest.mark.parametrize("key", sorted(_DRIVEN))
def test_with_no_environment_lines_a_c_host_runs_every_fmu_as_fmpy_does(
        c_host, all_fmus, descriptions, key):
    """No LD_PRELOAD, no PYTHONPATH: each FMU instantiates, steps 20 times with one
    input held and gives exactly the output fmpy gives for the same calls; the host's
    environment is left as it was."""
    name_in, value, name_out = _DRIVEN[key]
    variables = {v.name: v.valueReference for v in descriptions[key].modelVariables}
    vr_in, vr_out = variables[name_in], variables[name_out]
    proc = _run(c_host, all_fmus[key], _bare_env(), str(vr_in), str(value), str(vr_out), "20")
    got, status = _output(proc)
    assert status == 0, proc.stdout
    assert "[4]" not in proc.stdout and "[3]" not in proc.stdout
    assert "PYTHONPATH after instantiation: (unset)" in proc.stdout
    want = _through_fmpy(all_fmus[key], key, vr_in, value, vr_out, 20)
    assert got == want
    if key == "plant":
        assert want > 0.0  # 1 N m for 20 ms turns the hub forward
    elif key == "encoder":
        assert abs(want - 0.1) <= 2 * 3.141592653589793 / 4096  # one 12-bit count
    elif key == "observer":
        assert 0.0 < want < 0.1  # the estimate moves toward the measurement
    else:
        assert want != 0.0  # the controller answers the 0.1 rad error


def _another_installation(folder: Path) -> Path:
    """The ``bin`` of a bogus Python installation: a ``python3`` beside an empty standard
    library (``lib/python3.X/os.py`` and ``lib-dynload``, the landmarks Python's path
    search looks for), as a host's PATH may lead to another Python than the FMU's."""
    import sys

    lib = folder / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}"
    (lib / "lib-dynload").mkdir(parents=True)
    (lib / "os.py").write_text("")
    (folder / "bin").mkdir()
    (folder / "bin" / "python3").write_text("#!/bin/sh\nexit 1\n")
    (folder / "bin" / "python3").chmod(0o755)
    return folder / "bin"


@pytest.mark.parametrize("key", ["encoder", "observer"])
def test_another_python3_first_on_the_hosts_path_changes_nothing(
        c_host, all_fmus, descriptions, tmp_path, key):
    """An embedded Python not told its home takes its standard library from beside the
    first ``python3`` on PATH. The FMU starts the recorded libpython with the recorded
    home, so a host whose PATH leads to another installation first (a system Python of
    another release: "No module named 'math'"; here an empty one, which would abort
    Python's start-up) runs the FMU exactly as fmpy does, and its environment is its own
    again after instantiation."""
    name_in, value, name_out = _DRIVEN[key]
    variables = {v.name: v.valueReference for v in descriptions[key].modelVariables}
    vr_in, vr_out = variables[name_in], variables[name_out]
    env = _bare_env(PATH=f"{_another_installation(tmp_path)}:/usr/bin:/bin")
    env.pop("PYTHONHOME", None)
    proc = _run(c_host, all_fmus[key], env, str(vr_in), str(value), str(vr_out), "20")
    got, status = _output(proc)
    assert status == 0, proc.stdout
    assert "PYTHONHOME after instantiation: (unset)" in proc.stdout
    assert got == _through_fmpy(all_fmus[key], key, vr_in, value, vr_out, 20)


def test_the_hosts_own_pythonhome_is_left_to_it(c_host, all_fmus, tmp_path):
    """A PYTHONHOME the host sets wins over the record: pointed at the bogus installation,
    Python cannot start (the host's choice, not overridden), and a right one runs."""
    import sys

    bogus = _another_installation(tmp_path).parent
    proc = _run(c_host, all_fmus["encoder"], _bare_env(PYTHONHOME=str(bogus)))
    assert proc.returncode != 0
    assert "PYTHONHOME after instantiation" not in proc.stdout
    proc = _run(c_host, all_fmus["encoder"], _bare_env(PYTHONHOME=sys.base_prefix))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert f"PYTHONHOME after instantiation: {sys.base_prefix}\n" in proc.stdout


def test_the_record_names_the_building_pythons_home(all_fmus):
    import sys

    archive = open_fmu(all_fmus["csmc"])
    record = dict(line.split("=", 1) for line in
                  (Path(archive.unzipdir) / "resources" / PYTHON_RECORD).read_text().splitlines()
                  if not line.startswith("#"))
    assert record["home"].split(":") in ([sys.base_prefix], [sys.base_prefix, sys.base_exec_prefix])
    assert (Path(record["home"].split(":")[0]) / "lib" /
            f"python{record['version']}" / "os.py").is_file()


def _broken_copy(all_fmus, tmp_path: Path, key: str, libpython: str | None) -> tuple:
    """The FMU unpacked into a folder with a space, its record naming ``libpython``
    (None: no record at all): ``(folder, guid, model)``."""
    archive = open_fmu(all_fmus[key])
    folder = tmp_path / "an fmu" / key
    shutil.copytree(archive.unzipdir, folder)
    record = folder / "resources" / PYTHON_RECORD
    if libpython is None:
        record.unlink()
    else:
        lines = [f"libpython={libpython}" if line.startswith("libpython=") else line
                 for line in record.read_text().splitlines()]
        record.write_text("\n".join(lines) + "\n")
    return folder, archive.description.guid, archive.model_identifier


def test_the_record_names_the_building_pythons_libpython_and_site_packages(all_fmus):
    import sys

    import numpy

    archive = open_fmu(all_fmus["csmc"])
    record = dict(line.split("=", 1) for line in
                  (Path(archive.unzipdir) / "resources" / PYTHON_RECORD).read_text().splitlines()
                  if not line.startswith("#"))
    assert record["version"] == f"{sys.version_info.major}.{sys.version_info.minor}"
    assert Path(record["libpython"]).is_file()
    assert Path(record["libpython"]).name.startswith(f"libpython{record['version']}")
    folders = record["pythonpath"].split(":")
    assert str(Path(numpy.__file__).resolve().parent.parent) in folders


def test_a_libpython_override_is_loaded_instead_of_the_recorded_one(c_host, all_fmus,
                                                                     descriptions, tmp_path):
    """FLEXLINK_LIBPYTHON (what ``--host-env`` prints) runs an FMU whose recorded
    libpython is gone; a bogus override falls back to the recorded one."""
    tau, theta = _plant_vrs(descriptions)
    folder, guid, model = _broken_copy(all_fmus, tmp_path, "plant", "/nonexistent/libpython.so")
    lines = dict(line.removeprefix("export ").split("=", 1) for line in host_environment())
    run = ("1.0", str(theta), "20")
    got, status = _output(_run_unpacked(
        c_host, folder, guid, model,
        _bare_env(**{LIBPYTHON_VARIABLE: lines[LIBPYTHON_VARIABLE]}), str(tau), *run))
    fallback, fallback_status = _output(_run(
        c_host, all_fmus["plant"], _bare_env(**{LIBPYTHON_VARIABLE: "/nonexistent/x.so"}),
        str(tau), *run))
    want = _through_fmpy(all_fmus["plant"], "plant", tau, 1.0, theta, 20)
    assert (got, status) == (fallback, fallback_status) == (want, 0)


@pytest.mark.parametrize("override", ["bogus", "not-libpython", "unset"])
@pytest.mark.parametrize("recorded", ["bogus", "missing"])
def test_with_no_libpython_to_load_the_message_names_what_was_tried(
        c_host, all_fmus, tmp_path, override, recorded):
    bogus_record = "/nonexistent/recorded/libpython3.x.so.1.0"
    folder, guid, model = _broken_copy(all_fmus, tmp_path, "csmc",
                                       bogus_record if recorded == "bogus" else None)
    chosen = {"bogus": "/nonexistent/chosen/libpython.so",
              "not-libpython": ctypes.util.find_library("m")}.get(override)
    env = _bare_env(**({LIBPYTHON_VARIABLE: chosen} if chosen else {}))
    line = _fatal(_run_unpacked(c_host, folder, guid, model, env))
    assert "this FMU runs Python code and no libpython is loaded in this process" in line
    if override == "unset":
        assert f"{LIBPYTHON_VARIABLE} is not set" in line
    else:
        assert f"{LIBPYTHON_VARIABLE}={chosen}: " in line
    if override == "not-libpython":
        assert "not a libpython" in line
    record = str(folder / "resources" / PYTHON_RECORD)
    if recorded == "bogus":
        assert f"the libpython the FMU was built with, {bogus_record} ({record})" in line
    else:
        assert f"record of the Python it was built with is missing ({record})" in line
    assert all(text in line for text in _placeholders())  # the same lines as the docs
    assert "`flexlink export --host-env`" in line


def test_without_numpy_the_shim_says_what_to_put_on_the_path(c_host, all_fmus, tmp_path):
    # a Python whose numpy is missing: a numpy package first on the host's path that
    # fails to import the way a missing one does (the host's PYTHONPATH comes first)
    (tmp_path / "numpy").mkdir()
    (tmp_path / "numpy" / "__init__.py").write_text(
        'raise ModuleNotFoundError("No module named \'numpy\'", name="numpy")\n')
    line = _fatal(_run(c_host, all_fmus["csmc"], _bare_env(PYTHONPATH=str(tmp_path))))
    assert "a Python module this FMU needs is missing" in line
    assert "the FMU added the site-packages it was built with" in line
    assert all(text in line for text in _placeholders())


def _other_version_libpython() -> Path | None:
    """A shared libpython of another Python 3 version beside this one's (pyenv's layout)."""
    import sys
    import sysconfig

    mine = sysconfig.get_config_var("INSTSONAME")
    for lib in sorted(Path(sys.base_prefix).parent.glob("3.*/lib/libpython3.*.so.1.0")):
        if lib.name != mine and lib.resolve().parent.parent != Path(sys.base_prefix).resolve():
            return lib
    return None


def test_another_pythons_libpython_gets_no_recorded_site_packages(c_host, all_fmus):
    """The recorded site-packages hold compiled modules of the building Python's version:
    for a libpython of another version they are not put on its path, and the message
    says so and names both versions."""
    import sys

    other = _other_version_libpython()
    if other is None:
        pytest.skip("no libpython of another Python version on this machine")
    line = _fatal(_run(c_host, all_fmus["csmc"], _bare_env(**{LIBPYTHON_VARIABLE: str(other)})))
    assert "a Python module this FMU needs is missing" in line
    mine = f"{sys.version_info.major}.{sys.version_info.minor}"
    assert (f"the site-packages of the Python {mine} the FMU was built with were not added "
            f"to the path of this Python {other.name.removeprefix('libpython').split('.so')[0]}."
            in line), line


@pytest.mark.parametrize("lines", ["host-env", "ld-preload"])
def test_with_the_override_lines_a_c_host_runs_the_fmu(c_host, all_fmus, descriptions, lines):
    """The lines of ``flexlink export --host-env``, or libpython preloaded as before,
    change nothing: the plant driven by 1 N m for 20 steps turns exactly as through fmpy,
    and the host's PYTHONPATH is its own again after instantiation."""
    tau, theta = _plant_vrs(descriptions)
    env = _host_env()
    if lines == "ld-preload":
        env["LD_PRELOAD"] = env.pop(LIBPYTHON_VARIABLE)
    proc = _run(c_host, all_fmus["plant"], env, str(tau), "1.0", str(theta), "20")
    got, status = _output(proc)
    assert status == 0
    assert f"PYTHONPATH after instantiation: {env['PYTHONPATH']}\n" in proc.stdout
    want = _through_fmpy(all_fmus["plant"], "plant", tau, 1.0, theta, 20)
    assert want > 0.0
    assert got == want


_THREADED_HOST = r"""
#include <dlfcn.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {}

static fmi2SetRealTYPE* set_real;
static fmi2GetRealTYPE* get_real;
static fmi2DoStepTYPE* do_step;
static fmi2Component c;
static fmi2ValueReference in, out;
static fmi2Real u;
static int steps, bad;
static pthread_mutex_t lock = PTHREAD_MUTEX_INITIALIZER;
static pthread_cond_t cond = PTHREAD_COND_INITIALIZER;
static int done, counted;

static void one_step(int k) {
    bad |= set_real(c, &in, 1, &u);
    bad |= do_step(c, k * 1e-3, 1e-3, fmi2True);
}

/* Python's thread states, counted holding the GIL (the calling one included). */
static int thread_states(void) {
    int (*ensure)(void) = dlsym(RTLD_DEFAULT, "PyGILState_Ensure");
    void (*release)(int) = dlsym(RTLD_DEFAULT, "PyGILState_Release");
    void* (*main_interp)(void) = dlsym(RTLD_DEFAULT, "PyInterpreterState_Main");
    void* (*head)(void*) = dlsym(RTLD_DEFAULT, "PyInterpreterState_ThreadHead");
    void* (*next)(void*) = dlsym(RTLD_DEFAULT, "PyThreadState_Next");
    int gil = ensure(), n = 0;
    for (void* t = head(main_interp()); t; t = next(t)) n++;
    release(gil);
    return n;
}

/* pool: every step in one thread, which waits to be counted before it ends */
static void* pool_worker(void* arg) {
    for (int k = 0; k < steps; k++) one_step(k);
    pthread_mutex_lock(&lock);
    done = 1;
    pthread_cond_broadcast(&cond);
    while (!counted) pthread_cond_wait(&cond, &lock);
    pthread_mutex_unlock(&lock);
    return NULL;
}

static void* fresh_worker(void* arg) {
    one_step((int)(long)arg);
    return NULL;
}

/* host BINARY GUID RESOURCES INPUT_VR VALUE OUTPUT_VR STEPS pool|fresh|unload */
int main(int argc, char** argv) {
    void* lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib || argc != 9) { printf("dlopen failed or bad arguments\n"); return 2; }
#define GET(name) name##TYPE* name = (name##TYPE*)dlsym(lib, #name)
    GET(fmi2Instantiate); GET(fmi2SetupExperiment); GET(fmi2EnterInitializationMode);
    GET(fmi2ExitInitializationMode); GET(fmi2Terminate); GET(fmi2FreeInstance);
    set_real = dlsym(lib, "fmi2SetReal");
    get_real = dlsym(lib, "fmi2GetReal");
    do_step = dlsym(lib, "fmi2DoStep");
    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    c = fmi2Instantiate("host", fmi2CoSimulation, argv[2], argv[3], &callbacks, fmi2False,
                        fmi2False);
    if (!c) { printf("fmi2Instantiate returned NULL\n"); return 1; }
    in = atoi(argv[4]); u = atof(argv[5]); out = atoi(argv[6]); steps = atoi(argv[7]);
    bad |= fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0);
    bad |= fmi2EnterInitializationMode(c);
    bad |= fmi2ExitInitializationMode(c);
    int before = thread_states(), during = -1;
    pthread_t t;
    if (!strcmp(argv[8], "unload")) { /* the library goes while the worker lives on */
        pthread_create(&t, NULL, pool_worker, NULL);
        pthread_mutex_lock(&lock);
        while (!done) pthread_cond_wait(&cond, &lock);
        pthread_mutex_unlock(&lock);
        fmi2Terminate(c);
        fmi2FreeInstance(c);
        dlclose(lib);
        pthread_mutex_lock(&lock);
        counted = 1;
        pthread_cond_broadcast(&cond);
        pthread_mutex_unlock(&lock);
        pthread_join(t, NULL);
        printf("unloaded 1 status %d\n", bad);
        return 0;
    }
    if (!strcmp(argv[8], "pool")) {
        pthread_create(&t, NULL, pool_worker, NULL);
        pthread_mutex_lock(&lock);
        while (!done) pthread_cond_wait(&cond, &lock);
        during = thread_states();
        counted = 1;
        pthread_cond_broadcast(&cond);
        pthread_mutex_unlock(&lock);
        pthread_join(t, NULL);
    } else {
        for (long k = 0; k < steps; k++) {
            pthread_create(&t, NULL, fresh_worker, (void*)k);
            pthread_join(t, NULL);
        }
    }
    fmi2Real y = 0.0;
    bad |= get_real(c, &out, 1, &y); /* a fast call from the host's main thread */
    printf("before %d during %d after %d output %.17g status %d\n", before, during,
           thread_states(), y, bad);
    fmi2Terminate(c);
    fmi2FreeInstance(c);
    return 0;
}
"""


@pytest.fixture(scope="module")
def threaded_host(tmp_path_factory) -> Path:
    return _compile_host(tmp_path_factory.mktemp("threaded-host"), _THREADED_HOST, "-ldl",
                         "-pthread")


def _threaded_run(threaded_host, fmu, descriptions, mode: str, steps: int) -> dict:
    tau, theta = _plant_vrs(descriptions)
    proc = _run(threaded_host, fmu, _bare_env(), str(tau), "1.0", str(theta), str(steps), mode)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    words = proc.stdout.split()
    return {words[i]: float(words[i + 1]) for i in range(0, len(words), 2)}


@pytest.mark.parametrize("mode", ["pool", "fresh"])
def test_a_host_thread_keeps_one_python_thread_state_and_frees_it_when_it_ends(
        threaded_host, c_host, all_fmus, descriptions, mode):
    """A C master's worker threads (Python did not start them) step the plant: a pool
    thread keeps one thread state for all its calls, freed as the thread ends; a thread
    per step leaves none behind. The plant turns exactly as when the host's main thread
    makes every call. (Checked by hand with CPython 3.11, 3.12 and 3.13 as the host's
    Python: from 3.12 on, freeing a state from another thread would unbind the
    caller's own.)"""
    run = _threaded_run(threaded_host, all_fmus["plant"], descriptions, mode, 40)
    assert run["status"] == 0
    assert run["after"] == run["before"]  # nothing left of the host's threads
    if mode == "pool":
        assert run["during"] == run["before"] + 1  # the worker's state, kept between calls
    tau, theta = _plant_vrs(descriptions)
    proc = _run(c_host, all_fmus["plant"], _bare_env(), str(tau), "1.0", str(theta), "40")
    words = proc.stdout.split()
    assert run["output"] == float(words[words.index("output") + 1]) > 0.0


def test_a_host_thread_that_outlives_the_unloaded_fmu_ends_cleanly(threaded_host, all_fmus,
                                                                    descriptions):
    """The FMU's binary is unloaded while a worker thread that kept a thread state still
    runs: the thread then ends without calling into the unloaded library."""
    run = _threaded_run(threaded_host, all_fmus["plant"], descriptions, "unload", 10)
    assert run == {"unloaded": 1.0, "status": 0.0}
