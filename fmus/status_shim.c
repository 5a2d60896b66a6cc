/*
 * flexlink FMI 2.0 status shim.
 *
 * pythonfmu's runtime can only answer fmi2OK, fmi2Discard (do_step returned
 * False) or fmi2Fatal (a Python exception, after which the instance is gone).
 * FMI 2.0 wants fmi2Error for a bad input, a bad step or a forbidden call, with
 * the instance still alive. This library is the FMU's binary: it loads
 * pythonfmu's runtime (<modelIdentifier>_pythonfmu.so next to it), forwards
 * every call, and answers fmi2Error when the Python slave logged a message with
 * fmi2Error status during the call. Nothing else changes.
 *
 * pythonfmu's runtime uses CPython without linking to it, so in a process
 * without libpython loaded globally (a C host: fmuCheck, fmusim, libcosim) its
 * dlopen would fail ("undefined symbol: _Py_NoneStruct"). fmi2Instantiate then
 * loads the libpython the FMU was built with, recorded at build time in
 * resources/flexlink-python.txt (FLEXLINK_LIBPYTHON overrides it), and makes
 * the recorded site-packages importable (below: finding Python). When neither
 * loads, or numpy or scipy cannot be imported, it logs what was tried and what
 * to set with fmi2Fatal and returns NULL.
 *
 * The per-step calls take a shorter way (the fast path, below): pythonfmu's
 * runtime builds its argument lists with Py_BuildValue, looks each method up by
 * name and scans the log queue on every call, about 2 us of a 3 us fmi2SetReal.
 * Once the instance has stepped into "step complete", fmi2SetReal of finite
 * values into Real inputs is held here and handed over with the next call that
 * reaches Python; fmi2GetReal and fmi2DoStep call the slave's guarded methods
 * directly. The slave's code and its checks are the same either way; the
 * environment variable FLEXLINK_FMU_FAST_PATH=0 turns the fast path off.
 *
 * A host thread that Python did not start (a C master's worker, such as
 * libcosim's pool) keeps one Python thread state from its first fast call to its
 * end, instead of one made and freed by every call (below: host threads).
 */
#define _GNU_SOURCE
#include <ctype.h>
#include <dlfcn.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#ifndef INNER_SUFFIX
#define INNER_SUFFIX "_pythonfmu.so"
#endif

/* What a host may set to choose the Python (flexlink.export.host). */
#define LIBPYTHON_VARIABLE "FLEXLINK_LIBPYTHON"
#define HOST_ENVIRONMENT \
    LIBPYTHON_VARIABLE "=<python-prefix>/lib/libpython3.<minor>.so.1.0 and " \
    "PYTHONPATH=<site-packages holding numpy, scipy and pythonfmu>; " \
    "`flexlink export --host-env` prints both lines for the machine it runs on"
/* Beside the FMU's other resources: the Python it was built with (flexlink.fmus.native). */
#define PYTHON_RECORD "flexlink-python.txt"

typedef struct {
    fmi2Component inner;
    fmi2CallbackFunctions callbacks; /* handed to the runtime; must outlive it */
    fmi2CallbackFunctions user;
    int user_logging;
    int error_logged;
    int module_missing; /* the runtime reported a failed Python import */
    char* name;
    struct FastPath* fast; /* NULL: every call goes through pythonfmu's runtime */
} Shim;

static void* inner_lib = NULL;
static char load_error[1024] = "";

#define INNER(name) static name##TYPE* inner_##name = NULL;
INNER(fmi2GetTypesPlatform) INNER(fmi2GetVersion) INNER(fmi2SetDebugLogging)
INNER(fmi2Instantiate) INNER(fmi2FreeInstance) INNER(fmi2SetupExperiment)
INNER(fmi2EnterInitializationMode) INNER(fmi2ExitInitializationMode) INNER(fmi2Terminate)
INNER(fmi2Reset) INNER(fmi2GetReal) INNER(fmi2GetInteger) INNER(fmi2GetBoolean)
INNER(fmi2GetString) INNER(fmi2SetReal) INNER(fmi2SetInteger) INNER(fmi2SetBoolean)
INNER(fmi2SetString) INNER(fmi2GetFMUstate) INNER(fmi2SetFMUstate) INNER(fmi2FreeFMUstate)
INNER(fmi2SerializedFMUstateSize) INNER(fmi2SerializeFMUstate) INNER(fmi2DeSerializeFMUstate)
INNER(fmi2GetDirectionalDerivative) INNER(fmi2SetRealInputDerivatives)
INNER(fmi2GetRealOutputDerivatives) INNER(fmi2DoStep) INNER(fmi2CancelStep)
INNER(fmi2GetStatus) INNER(fmi2GetRealStatus) INNER(fmi2GetIntegerStatus)
INNER(fmi2GetBooleanStatus) INNER(fmi2GetStringStatus)

static void reset_python_state(void);
static void forget_kept_states(void);

static int load_failed(const char* why) {
    snprintf(load_error, sizeof(load_error), "%s", why ? why : "unknown error");
    return 0;
}

static int load_inner(void) {
    if (inner_lib) return 1;
    Dl_info info;
    if (!dladdr((void*)&load_inner, &info) || !info.dli_fname)
        return load_failed("cannot find this binary's own path");
    char path[4096];
    size_t n = strlen(info.dli_fname);
    if (n < 3 || n + sizeof(INNER_SUFFIX) >= sizeof(path))
        return load_failed("this binary's path is too long");
    memcpy(path, info.dli_fname, n - 3); /* drop ".so" */
    strcpy(path + n - 3, INNER_SUFFIX);
    void* lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) return load_failed(dlerror());
#define LOAD(name) inner_##name = (name##TYPE*)dlsym(lib, #name); \
    if (!inner_##name) { load_failed(dlerror()); dlclose(lib); return 0; }
    LOAD(fmi2GetTypesPlatform) LOAD(fmi2GetVersion) LOAD(fmi2SetDebugLogging)
    LOAD(fmi2Instantiate) LOAD(fmi2FreeInstance) LOAD(fmi2SetupExperiment)
    LOAD(fmi2EnterInitializationMode) LOAD(fmi2ExitInitializationMode) LOAD(fmi2Terminate)
    LOAD(fmi2Reset) LOAD(fmi2GetReal) LOAD(fmi2GetInteger) LOAD(fmi2GetBoolean)
    LOAD(fmi2GetString) LOAD(fmi2SetReal) LOAD(fmi2SetInteger) LOAD(fmi2SetBoolean)
    LOAD(fmi2SetString) LOAD(fmi2GetFMUstate) LOAD(fmi2SetFMUstate) LOAD(fmi2FreeFMUstate)
    LOAD(fmi2SerializedFMUstateSize) LOAD(fmi2SerializeFMUstate) LOAD(fmi2DeSerializeFMUstate)
    LOAD(fmi2GetDirectionalDerivative) LOAD(fmi2SetRealInputDerivatives)
    LOAD(fmi2GetRealOutputDerivatives) LOAD(fmi2DoStep) LOAD(fmi2CancelStep)
    LOAD(fmi2GetStatus) LOAD(fmi2GetRealStatus) LOAD(fmi2GetIntegerStatus)
    LOAD(fmi2GetBooleanStatus) LOAD(fmi2GetStringStatus)
    inner_lib = lib;
    atexit(reset_python_state);
    return 1;
}

/*
 * pythonfmu's runtime has a library destructor (finalizePythonInterpreter) that
 * resets a static shared_ptr. If the runtime is still loaded when the process
 * exits, the C++ exit handlers destroy that shared_ptr first and the destructor
 * then releases it again: a double free that corrupts the heap at exit (seen
 * with valgrind; the first pythonfmu runtime loaded in a process cannot be
 * unloaded, since the others bind to its unique C++ symbols). Resetting it
 * from an exit handler registered after the runtime's own (so it runs before
 * them, at exit or when this library is unloaded) leaves nothing to release twice.
 */
static void reset_python_state(void) {
    if (!inner_lib) return;
    forget_kept_states();
    void (*reset)(void) = (void (*)(void))dlsym(inner_lib, "finalizePythonInterpreter");
    if (reset) reset();
}

/* On unload (library destructors run before this library's exit handlers). */
__attribute__((destructor)) static void release_inner(void) {
    if (inner_lib) {
        reset_python_state();
        dlclose(inner_lib);
        inner_lib = NULL;
    }
}


static void shim_logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                        fmi2String category, fmi2String message, ...) {
    Shim* s = (Shim*)env;
    char text[8192];
    va_list args;
    va_start(args, message);
    vsnprintf(text, sizeof(text), message ? message : "", args);
    va_end(args);
    if (status >= fmi2Error) s->error_logged = 1;
    if (strstr(text, "ModuleNotFoundError") || strstr(text, "No module named"))
        s->module_missing = 1;
    if (s->user.logger && (s->user_logging || status >= fmi2Warning))
        s->user.logger(s->user.componentEnvironment, instance, status, category, "%s", text);
}

/* The status of a call: the runtime's, raised to fmi2Error when an error was logged. */
static fmi2Status settle(Shim* s, fmi2Status status) {
    if (s->error_logged && status < fmi2Error) status = fmi2Error;
    s->error_logged = 0;
    return status;
}


/* shim_python.h's way of logging: through the host's logger, as the runtime does. */
static void shim_say(Shim* s, int status, const char* category, const char* text) {
    shim_logger(s, s->name, (fmi2Status)status, category, "%s", text);
}

#define SHIM_GET_CALL "fmi2GetReal"
#define SHIM_STEP_CALL "fmi2DoStep"
#include "shim_python.h"

const char* fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char* fmi2GetVersion(void) { return fmi2Version; }

/* The host's logger, before there is an instance to log through. */
#define HOST_LOG(...) do { \
        if (functions && functions->logger) \
            functions->logger(functions->componentEnvironment, name, fmi2Fatal, \
                              "logStatusFatal", __VA_ARGS__); \
    } while (0)

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions* functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    /* Until Python runs: one start at a time. Not after, when a host could hold the GIL
     * while it waits for this lock and another instantiation holds the lock while it
     * waits for the GIL. */
    int starting = !python_running();
    if (starting) pthread_mutex_lock(&start_lock);
    if (!load_python(resources)) {
        if (starting) pthread_mutex_unlock(&start_lock);
        HOST_LOG("this FMU runs Python code and no libpython is loaded in this process; "
                 "none could be loaded: %s. Set %s", python_error, HOST_ENVIRONMENT);
        return NULL;
    }
    if (!load_inner()) {
        if (starting) pthread_mutex_unlock(&start_lock);
        HOST_LOG("cannot load the pythonfmu runtime next to this binary (%s); this FMU runs "
                 "Python code: set %s", load_error, HOST_ENVIRONMENT);
        return NULL;
    }
    Shim* s = (Shim*)calloc(1, sizeof(Shim));
    if (!s) {
        if (starting) pthread_mutex_unlock(&start_lock);
        return NULL;
    }
    if (functions) s->user = *functions;
    s->callbacks = s->user;
    s->callbacks.logger = shim_logger;
    s->callbacks.componentEnvironment = s;
    s->user_logging = loggingOn;
    if (starting) add_recorded_path(resources);
    /* Logging stays on inside so that error messages always reach the shim. */
    s->inner = inner_fmi2Instantiate(name, type, guid, resources, &s->callbacks, visible, fmi2True);
    if (starting) {
        restore_path();
        pthread_mutex_unlock(&start_lock);
    }
    if (!s->inner) {
        if (s->module_missing && s->user.logger)
            s->user.logger(s->user.componentEnvironment, name, fmi2Fatal, "logStatusFatal",
                           "a Python module this FMU needs is missing in the host's Python "
                           "(numpy, scipy and pythonfmu must be importable%s%s): set %s",
                           path_note[0] ? "; " : "", path_note, HOST_ENVIRONMENT);
        free(s);
        return NULL;
    }
    s->error_logged = 0;
    s->name = strdup(name ? name : "");
    attach(s);
    return s;
}

void fmi2FreeInstance(fmi2Component c) {
    Shim* s = (Shim*)c;
    if (!s) return;
    detach(s);
    inner_fmi2FreeInstance(s->inner);
    free(s->name);
    free(s);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]) {
    Shim* s = (Shim*)c;
    s->user_logging = on;
    return settle(s, inner_fmi2SetDebugLogging(s->inner, fmi2True, n, cats));
}

#define S ((Shim*)c)
/* Through pythonfmu's runtime, once the held input values are handed over. */
#define FORWARD(call) do { \
        fmi2Status held_ = flush_held(S); \
        if (held_ >= fmi2Error) return held_; \
        fmi2Status status_ = settle(S, call); \
        if (S->fast && status_ >= fmi2Error) S->fast->holding = 0; \
        return status_; \
    } while (0)
/* The same, for calls after which inputs may no longer be held here. */
#define FORWARD_AND_STOP_HOLDING(call) do { \
        if (S->fast) S->fast->holding = 0; \
        FORWARD(call); \
    } while (0)

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0,
                               fmi2Boolean sd, fmi2Real t1) {
    FORWARD(inner_fmi2SetupExperiment(S->inner, td, tol, t0, sd, t1));
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { FORWARD_AND_STOP_HOLDING(inner_fmi2EnterInitializationMode(S->inner)); }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    fmi2Status status = flush_held(S);
    if (status >= fmi2Error) return status;
    status = settle(S, inner_fmi2ExitInitializationMode(S->inner));
    if (S->fast) S->fast->holding = status == fmi2OK;
    return status;
}
fmi2Status fmi2Terminate(fmi2Component c) { FORWARD_AND_STOP_HOLDING(inner_fmi2Terminate(S->inner)); }
fmi2Status fmi2Reset(fmi2Component c) {
    if (S->fast) {
        S->fast->holding = 0;
        S->fast->n_held = 0; /* a reset forgets them anyway */
    }
    fmi2Status status = settle(S, inner_fmi2Reset(S->inner));
    if (S->fast) attach(S); /* pythonfmu's runtime answers fmi2Reset with a new slave */
    return status;
}
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    if (S->fast && (n == 0 || (vr && v))) {
        int gil = enter_python();
        fmi2Status status = fast_get(S, vr, n, v);
        py.gil_release(gil);
        return status;
    }
    FORWARD(inner_fmi2GetReal(S->inner, vr, n, v));
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) { FORWARD(inner_fmi2GetInteger(S->inner, vr, n, v)); }
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) { FORWARD(inner_fmi2GetBoolean(S->inner, vr, n, v)); }
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) { FORWARD(inner_fmi2GetString(S->inner, vr, n, v)); }
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    FastPath* f = S->fast;
    if (f && can_hold(f, vr, n, v)) {
        memcpy(f->held_vr + f->n_held, vr, n * sizeof(*vr));
        memcpy(f->held_value + f->n_held, v, n * sizeof(*v));
        f->n_held += n;
        return fmi2OK;
    }
    FORWARD(inner_fmi2SetReal(S->inner, vr, n, v));
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) { FORWARD(inner_fmi2SetInteger(S->inner, vr, n, v)); }
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) { FORWARD(inner_fmi2SetBoolean(S->inner, vr, n, v)); }
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) { FORWARD(inner_fmi2SetString(S->inner, vr, n, v)); }
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate* st) { FORWARD(inner_fmi2GetFMUstate(S->inner, st)); }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate st) { FORWARD_AND_STOP_HOLDING(inner_fmi2SetFMUstate(S->inner, st)); }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate* st) { FORWARD(inner_fmi2FreeFMUstate(S->inner, st)); }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate st, size_t* n) { FORWARD(inner_fmi2SerializedFMUstateSize(S->inner, st, n)); }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate st, fmi2Byte b[], size_t n) { FORWARD(inner_fmi2SerializeFMUstate(S->inner, st, b, n)); }
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate* st) { FORWARD(inner_fmi2DeSerializeFMUstate(S->inner, b, n, st)); }
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real dv[], fmi2Real df[]) {
    FORWARD(inner_fmi2GetDirectionalDerivative(S->inner, u, nu, z, nz, dv, df));
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer o[], const fmi2Real v[]) {
    FORWARD(inner_fmi2SetRealInputDerivatives(S->inner, vr, n, o, v));
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer o[], fmi2Real v[]) {
    FORWARD(inner_fmi2GetRealOutputDerivatives(S->inner, vr, n, o, v));
}
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSet) {
    if (S->fast) {
        int gil = enter_python();
        fmi2Status status = fast_step(S, t, h);
        py.gil_release(gil);
        return status;
    }
    FORWARD(inner_fmi2DoStep(S->inner, t, h, noSet));
}
fmi2Status fmi2CancelStep(fmi2Component c) { FORWARD(inner_fmi2CancelStep(S->inner)); }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status* v) { FORWARD(inner_fmi2GetStatus(S->inner, k, v)); }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real* v) { FORWARD(inner_fmi2GetRealStatus(S->inner, k, v)); }
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer* v) { FORWARD(inner_fmi2GetIntegerStatus(S->inner, k, v)); }
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean* v) { FORWARD(inner_fmi2GetBooleanStatus(S->inner, k, v)); }
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String* v) { FORWARD(inner_fmi2GetStringStatus(S->inner, k, v)); }
