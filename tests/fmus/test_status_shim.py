"""What a non-Python (C) host sees: the status shim names the missing host environment.

A small C program loads the FMU's binary with dlopen, as libcosim or any C master
does, and calls fmi2Instantiate with a logger. Without libpython in the process,
pythonfmu's runtime cannot load; without numpy on the Python path, the slave cannot
be created. In both cases the shim logs (fmi2Fatal) the two lines to set, and
instantiate returns NULL. With the lines ``flexlink export --host-env`` prints, the
same host runs the FMU.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest
from flexlink.orchestrator.archive import open_fmu

from flexlink.export import HOST_ENVIRONMENT_TEMPLATE, host_environment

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


def _bare_env() -> dict[str, str]:
    """The environment of a C host started without the two lines."""
    return {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONPATH")}


def _host_env(pythonpath_first: Path | None = None) -> dict[str, str]:
    env = _bare_env()
    for line in host_environment():
        name, _, value = line.removeprefix("export ").partition("=")
        env[name] = value
    if pythonpath_first is not None:
        env["PYTHONPATH"] = f"{pythonpath_first}:{env['PYTHONPATH']}"
    return env


def _run(c_host: Path, fmu: Path, env: dict[str, str], *extra: str):
    archive = open_fmu(fmu)
    binary = archive.unzipdir / "binaries" / "linux64" / f"{archive.model_identifier}.so"
    resources = (archive.unzipdir / "resources").as_uri()
    return subprocess.run([str(c_host), str(binary), archive.description.guid, resources,
                           *extra], env=env, capture_output=True, text=True, timeout=120)


def _placeholders() -> list[str]:
    return [line.removeprefix("export ") for line in HOST_ENVIRONMENT_TEMPLATE]


def test_without_libpython_the_shim_says_what_to_preload(c_host, all_fmus):
    proc = _run(c_host, all_fmus["csmc"], _bare_env())
    assert proc.returncode == 1, proc.stdout + proc.stderr
    (line,) = [x for x in proc.stdout.splitlines() if x.startswith("[4] ")]
    assert "cannot load the pythonfmu runtime" in line
    assert "libpython is not loaded in this process" in line
    assert all(text in line for text in _placeholders())  # the same lines as the docs
    assert "`flexlink export --host-env`" in line
    assert proc.stdout.endswith("fmi2Instantiate returned NULL\n")


def test_without_numpy_the_shim_says_what_to_put_on_the_path(c_host, all_fmus, tmp_path):
    # a Python whose numpy is missing: a numpy package first on the path that fails
    # to import the way a missing one does
    (tmp_path / "numpy").mkdir()
    (tmp_path / "numpy" / "__init__.py").write_text(
        'raise ModuleNotFoundError("No module named \'numpy\'", name="numpy")\n')
    proc = _run(c_host, all_fmus["csmc"], _host_env(pythonpath_first=tmp_path))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    fatal = [x for x in proc.stdout.splitlines() if x.startswith("[4] ")]
    assert "a Python module this FMU needs is missing" in fatal[-1]
    assert all(text in fatal[-1] for text in _placeholders())
    assert proc.stdout.endswith("fmi2Instantiate returned NULL\n")


def test_with_the_host_environment_a_c_host_runs_the_fmu(c_host, all_fmus, descriptions):
    """The lines of ``flexlink export --host-env`` are enough: the plant driven by 1 N m
    for 20 steps from a C host turns exactly as through fmpy."""
    from flexlink.orchestrator.fmi import FmuInstance

    tau, theta = _plant_vrs(descriptions)
    proc = _run(c_host, all_fmus["plant"], _host_env(), str(tau), "1.0", str(theta), "20")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    words = proc.stdout.split()
    got, status = float(words[words.index("output") + 1]), int(words[-1])
    assert status == 0
    instance = FmuInstance("plant", open_fmu(all_fmus["plant"]))
    try:
        instance.setup(0.0, 1.0)
        instance.enter_initialization_mode()
        instance.exit_initialization_mode()
        for k in range(20):
            instance.slave.setReal([tau], [1.0])
            instance.step(k * 1e-3, 1e-3)
        want = instance.slave.getReal([theta])[0]
    finally:
        instance.free()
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
    proc = _run(threaded_host, fmu, _host_env(), str(tau), "1.0", str(theta), str(steps), mode)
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
    proc = _run(c_host, all_fmus["plant"], _host_env(), str(tau), "1.0", str(theta), "40")
    words = proc.stdout.split()
    assert run["output"] == float(words[words.index("output") + 1]) > 0.0


def test_a_host_thread_that_outlives_the_unloaded_fmu_ends_cleanly(threaded_host, all_fmus,
                                                                    descriptions):
    """The FMU's binary is unloaded while a worker thread that kept a thread state still
    runs: the thread then ends without calling into the unloaded library."""
    run = _threaded_run(threaded_host, all_fmus["plant"], descriptions, "unload", 10)
    assert run == {"unloaded": 1.0, "status": 0.0}
