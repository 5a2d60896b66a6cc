/*
 * flexlink FMI 3.0 status shim.
 *
 * What status_shim.c is for FMI 2.0, for pythonfmu3's runtime: pythonfmu3 answers
 * fmi3OK for a call whose Python slave logged an error (a refused call, a bad
 * value), fmi3Fatal for an exception (after which the instance is gone), and ends
 * the process for a function it does not implement (a C++ exception that crosses
 * the C interface). FMI 3.0 wants fmi3Error with the instance still alive. This
 * library is the FMU's binary: it loads pythonfmu3's runtime
 * (<modelIdentifier>_pythonfmu3.so next to it), forwards every call the slave
 * serves, answers fmi3Error when the slave logged a message with fmi3Error status
 * during the call, and answers fmi3Error itself, with a message naming the call,
 * for what these FMUs do not offer (model exchange, scheduled execution, event
 * and configuration modes, clocks, the other variable types, derivatives,
 * serialized states).
 *
 * As the FMI 2.0 shim (shim_python.h, shared by both): in a host that is not a
 * Python process fmi3InstantiateCoSimulation loads the libpython the FMU records
 * (FLEXLINK_LIBPYTHON overrides it) with the recorded site-packages on the path;
 * and the per-step calls take the fast path: fmi3SetFloat64 of finite values into
 * Float64 inputs is held here in step mode and handed over with the next call that
 * reaches Python, fmi3GetFloat64 and fmi3DoStep call the slave's guarded methods
 * directly (FLEXLINK_FMU_FAST_PATH=0 turns it off).
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"

#define INNER_SUFFIX "_pythonfmu3.so"
/* What a host may set to choose the Python (flexlink.export.host). */
#define LIBPYTHON_VARIABLE "FLEXLINK_LIBPYTHON"
#define HOST_ENVIRONMENT \
    LIBPYTHON_VARIABLE "=<python-prefix>/lib/libpython3.<minor>.so.1.0 and " \
    "PYTHONPATH=<site-packages holding numpy, scipy and pythonfmu3>; " \
    "`flexlink export --host-env` prints both lines for the machine it runs on"
/* Beside the FMU's other resources: the Python it was built with (flexlink.fmus.native). */
#define PYTHON_RECORD "flexlink-python.txt"

typedef struct {
    fmi3Instance inner;
    fmi3InstanceEnvironment user_env;
    fmi3LogMessageCallback user_log;
    int user_logging;
    int error_logged;
    int module_missing; /* the runtime reported a failed Python import */
    char* name;
    struct FastPath* fast; /* NULL: every call goes through pythonfmu3's runtime */
} Shim;

static void* inner_lib = NULL;
static char load_error[1024] = "";

/* The calls forwarded to pythonfmu3's runtime. */
#define FORWARDED(X) \
    X(fmi3InstantiateCoSimulation) X(fmi3FreeInstance) X(fmi3SetDebugLogging) \
    X(fmi3EnterInitializationMode) X(fmi3ExitInitializationMode) X(fmi3Terminate) \
    X(fmi3Reset) X(fmi3DoStep) \
    X(fmi3GetFloat64) X(fmi3GetInt32) X(fmi3GetInt64) X(fmi3GetUInt64) X(fmi3GetBoolean) \
    X(fmi3GetString) X(fmi3SetFloat64) X(fmi3SetInt32) X(fmi3SetInt64) X(fmi3SetUInt64) \
    X(fmi3SetBoolean) X(fmi3SetString) \
    X(fmi3GetFMUState) X(fmi3SetFMUState) X(fmi3FreeFMUState)

#define DECLARE(name) static name##TYPE* inner_##name = NULL;
FORWARDED(DECLARE)

static void forget_kept_states(void);

/* As in status_shim.c: pythonfmu3's runtime has the same library destructor
 * (finalizePythonInterpreter) as pythonfmu's, reset from an exit handler
 * registered after the runtime's own so that nothing is released twice. */
static void reset_python_state(void) {
    if (!inner_lib) return;
    forget_kept_states();
    void (*reset)(void) = (void (*)(void))dlsym(inner_lib, "finalizePythonInterpreter");
    if (reset) reset();
}

__attribute__((destructor)) static void release_inner(void) {
    if (inner_lib) {
        reset_python_state();
        dlclose(inner_lib);
        inner_lib = NULL;
    }
}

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
    FORWARDED(LOAD)
    inner_lib = lib;
    atexit(reset_python_state);
    return 1;
}

static void shim_log(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category,
                     fmi3String message) {
    Shim* s = (Shim*)env;
    if (status >= fmi3Error) s->error_logged = 1;
    if (message && (strstr(message, "ModuleNotFoundError") || strstr(message, "No module named")))
        s->module_missing = 1;
    if (s->user_log && (s->user_logging || status >= fmi3Warning))
        s->user_log(s->user_env, status, category, message);
}

/* The status of a call: the runtime's, raised to fmi3Error when an error was logged. */
static fmi3Status settle(Shim* s, fmi3Status status) {
    if (s->error_logged && status < fmi3Error) status = fmi3Error;
    s->error_logged = 0;
    return status;
}

/* shim_python.h's way of logging. */
static void shim_say(Shim* s, int status, const char* category, const char* text) {
    shim_log((fmi3InstanceEnvironment)s, (fmi3Status)status, category, text);
}

#define SHIM_GET_CALL "fmi3GetFloat64"
#define SHIM_STEP_CALL "fmi3DoStep"
#include "shim_python.h"

/* A call these FMUs do not offer: fmi3Error, said through the host's logger. */
static fmi3Status refuse(fmi3Instance instance, const char* call, const char* why) {
    Shim* s = (Shim*)instance;
    if (s && s->user_log) {
        char text[512];
        snprintf(text, sizeof(text), "%s is not supported by this FMU (%s)", call, why);
        s->user_log(s->user_env, fmi3Error, "logStatusError", text);
    }
    return fmi3Error;
}

/* ------------------------------------------------------------ instances */
const char* fmi3GetVersion(void) { return fmi3Version; }

fmi3Instance fmi3InstantiateCoSimulation(
    fmi3String name, fmi3String token, fmi3String resources, fmi3Boolean visible,
    fmi3Boolean loggingOn, fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
    const fmi3ValueReference required[], size_t nRequired, fmi3InstanceEnvironment env,
    fmi3LogMessageCallback logMessage, fmi3IntermediateUpdateCallback intermediateUpdate) {
    char text[sizeof(path_note) + sizeof(python_error) + 1024];
#define HOST_LOG(...) do { \
        if (logMessage) { \
            snprintf(text, sizeof(text), __VA_ARGS__); \
            logMessage(env, fmi3Fatal, "logStatusFatal", text); \
        } \
    } while (0)
    /* Until Python runs: one start at a time (see status_shim.c). */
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
        HOST_LOG("cannot load the pythonfmu3 runtime next to this binary (%s); this FMU runs "
                 "Python code: set %s", load_error, HOST_ENVIRONMENT);
        return NULL;
    }
    Shim* s = (Shim*)calloc(1, sizeof(Shim));
    if (!s) {
        if (starting) pthread_mutex_unlock(&start_lock);
        return NULL;
    }
    s->user_env = env;
    s->user_log = logMessage;
    s->user_logging = loggingOn;
    if (starting) add_recorded_path(resources);
    /* Logging stays on inside so that error messages always reach the shim. */
    s->inner = inner_fmi3InstantiateCoSimulation(
        name, token, resources, visible, fmi3True, eventModeUsed, earlyReturnAllowed,
        required, nRequired, (fmi3InstanceEnvironment)s, shim_log, intermediateUpdate);
    if (starting) {
        restore_path();
        pthread_mutex_unlock(&start_lock);
    }
    if (!s->inner) {
        if (s->module_missing)
            HOST_LOG("a Python module this FMU needs is missing in the host's Python (numpy, "
                     "scipy and pythonfmu3 must be importable%s%s): set %s",
                     path_note[0] ? "; " : "", path_note, HOST_ENVIRONMENT);
        free(s);
        return NULL;
    }
#undef HOST_LOG
    s->error_logged = 0;
    s->name = strdup(name ? name : "");
    attach(s);
    return s;
}

fmi3Instance fmi3InstantiateModelExchange(
    fmi3String name, fmi3String token, fmi3String resources, fmi3Boolean visible,
    fmi3Boolean loggingOn, fmi3InstanceEnvironment env, fmi3LogMessageCallback logMessage) {
    if (logMessage)
        logMessage(env, fmi3Error, "logStatusError",
                   "this FMU is a co-simulation FMU only (no model exchange)");
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String name, fmi3String token, fmi3String resources, fmi3Boolean visible,
    fmi3Boolean loggingOn, fmi3InstanceEnvironment env, fmi3LogMessageCallback logMessage,
    fmi3ClockUpdateCallback clockUpdate, fmi3LockPreemptionCallback lockPreemption,
    fmi3UnlockPreemptionCallback unlockPreemption) {
    if (logMessage)
        logMessage(env, fmi3Error, "logStatusError",
                   "this FMU is a co-simulation FMU only (no scheduled execution)");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) {
    Shim* s = (Shim*)instance;
    if (!s) return;
    detach(s);
    inner_fmi3FreeInstance(s->inner);
    free(s->name);
    free(s);
}

#define S ((Shim*)instance)
/* Through pythonfmu3's runtime, once the held input values are handed over. */
#define FORWARD(call) do { \
        fmi3Status held_ = (fmi3Status)flush_held(S); \
        if (held_ >= fmi3Error) return held_; \
        fmi3Status status_ = settle(S, call); \
        if (S->fast && status_ >= fmi3Error) S->fast->holding = 0; \
        return status_; \
    } while (0)
/* The same, for calls after which inputs may no longer be held here. */
#define FORWARD_AND_STOP_HOLDING(call) do { \
        if (S->fast) S->fast->holding = 0; \
        FORWARD(call); \
    } while (0)

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean on, size_t n,
                               const fmi3String categories[]) {
    S->user_logging = on;
    FORWARD(inner_fmi3SetDebugLogging(S->inner, fmi3True, n, categories));
}

/* ----------------------------------------------------------- life cycle */
fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    FORWARD_AND_STOP_HOLDING(inner_fmi3EnterInitializationMode(
        S->inner, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime));
}
fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    fmi3Status status = (fmi3Status)flush_held(S);
    if (status >= fmi3Error) return status;
    status = settle(S, inner_fmi3ExitInitializationMode(S->inner));
    if (S->fast) S->fast->holding = status == fmi3OK;
    return status;
}
fmi3Status fmi3Terminate(fmi3Instance instance) {
    FORWARD_AND_STOP_HOLDING(inner_fmi3Terminate(S->inner));
}
fmi3Status fmi3Reset(fmi3Instance instance) {
    if (S->fast) {
        S->fast->holding = 0;
        S->fast->n_held = 0; /* a reset forgets them anyway */
    }
    fmi3Status status = settle(S, inner_fmi3Reset(S->inner));
    if (S->fast) attach(S); /* pythonfmu3's runtime answers fmi3Reset with a new slave */
    return status;
}
fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSet,
                      fmi3Boolean* eventHandlingNeeded, fmi3Boolean* terminateSimulation,
                      fmi3Boolean* earlyReturn, fmi3Float64* lastSuccessfulTime) {
    /* no event mode, no early return: the step ends where it was asked to, or fails */
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (S->fast) {
        int gil = enter_python();
        fmi3Status status = (fmi3Status)fast_step(S, t, h);
        py.gil_release(gil);
        if (lastSuccessfulTime) *lastSuccessfulTime = status <= fmi3Warning ? t + h : t;
        return status;
    }
    FORWARD(inner_fmi3DoStep(S->inner, t, h, noSet, eventHandlingNeeded, terminateSimulation,
                             earlyReturn, lastSuccessfulTime));
}

#define NO_EVENTS "co-simulation without event mode, configuration mode or clocks"
fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    return refuse(instance, "fmi3EnterEventMode", NO_EVENTS);
}
fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    return refuse(instance, "fmi3EnterStepMode",
                  NO_EVENTS "; fmi3ExitInitializationMode enters step mode");
}
fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    return refuse(instance, "fmi3EnterConfigurationMode", "it has no structural parameters");
}
fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    return refuse(instance, "fmi3ExitConfigurationMode", "it has no structural parameters");
}
fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    return refuse(instance, "fmi3EvaluateDiscreteStates", NO_EVENTS);
}
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean* needUpdate,
                                    fmi3Boolean* terminate, fmi3Boolean* nominalsChanged,
                                    fmi3Boolean* valuesChanged, fmi3Boolean* nextDefined,
                                    fmi3Float64* nextTime) {
    return refuse(instance, "fmi3UpdateDiscreteStates", NO_EVENTS);
}

/* ------------------------------------------------------------ variables */
#define GETTER(T) \
    fmi3Status fmi3Get##T(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, \
                          fmi3##T values[], size_t nValues) { \
        FORWARD(inner_fmi3Get##T(S->inner, vr, nvr, values, nValues)); \
    } \
    fmi3Status fmi3Set##T(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, \
                          const fmi3##T values[], size_t nValues) { \
        FORWARD(inner_fmi3Set##T(S->inner, vr, nvr, values, nValues)); \
    }
GETTER(Int32) GETTER(Int64) GETTER(UInt64) GETTER(Boolean) GETTER(String)

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          fmi3Float64 values[], size_t nValues) {
    if (S->fast && nValues == nvr && (nvr == 0 || (vr && values))) {
        int gil = enter_python();
        fmi3Status status = (fmi3Status)fast_get(S, vr, nvr, values);
        py.gil_release(gil);
        return status;
    }
    FORWARD(inner_fmi3GetFloat64(S->inner, vr, nvr, values, nValues));
}
fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Float64 values[], size_t nValues) {
    struct FastPath* f = S->fast;
    if (f && nValues == nvr && can_hold(f, vr, nvr, values)) {
        memcpy(f->held_vr + f->n_held, vr, nvr * sizeof(*vr));
        memcpy(f->held_value + f->n_held, values, nvr * sizeof(*values));
        f->n_held += nvr;
        return fmi3OK;
    }
    FORWARD(inner_fmi3SetFloat64(S->inner, vr, nvr, values, nValues));
}

#define NO_TYPE "its variables are Float64, Int32, Boolean and String"
#define REFUSED_TYPE(T) \
    fmi3Status fmi3Get##T(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, \
                          fmi3##T values[], size_t nValues) { \
        return refuse(instance, "fmi3Get" #T, NO_TYPE); \
    } \
    fmi3Status fmi3Set##T(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, \
                          const fmi3##T values[], size_t nValues) { \
        return refuse(instance, "fmi3Set" #T, NO_TYPE); \
    }
REFUSED_TYPE(Float32) REFUSED_TYPE(Int8) REFUSED_TYPE(UInt8) REFUSED_TYPE(Int16)
REFUSED_TYPE(UInt16) REFUSED_TYPE(UInt32)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         size_t sizes[], fmi3Binary values[], size_t nValues) {
    return refuse(instance, "fmi3GetBinary", NO_TYPE);
}
fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         const size_t sizes[], const fmi3Binary values[], size_t nValues) {
    return refuse(instance, "fmi3SetBinary", NO_TYPE);
}
fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                        fmi3Clock values[]) {
    return refuse(instance, "fmi3GetClock", NO_EVENTS);
}
fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                        const fmi3Clock values[]) {
    return refuse(instance, "fmi3SetClock", NO_EVENTS);
}
fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[],
                                  size_t nvr, fmi3Float64 intervals[],
                                  fmi3IntervalQualifier qualifiers[]) {
    return refuse(instance, "fmi3GetIntervalDecimal", NO_EVENTS);
}
fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[],
                                   size_t nvr, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[]) {
    return refuse(instance, "fmi3GetIntervalFraction", NO_EVENTS);
}
fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[],
                               size_t nvr, fmi3Float64 shifts[]) {
    return refuse(instance, "fmi3GetShiftDecimal", NO_EVENTS);
}
fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[],
                                size_t nvr, fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    return refuse(instance, "fmi3GetShiftFraction", NO_EVENTS);
}
fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[],
                                  size_t nvr, const fmi3Float64 intervals[]) {
    return refuse(instance, "fmi3SetIntervalDecimal", NO_EVENTS);
}
fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[],
                                   size_t nvr, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[]) {
    return refuse(instance, "fmi3SetIntervalFraction", NO_EVENTS);
}
fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[],
                               size_t nvr, const fmi3Float64 shifts[]) {
    return refuse(instance, "fmi3SetShiftDecimal", NO_EVENTS);
}
fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[],
                                size_t nvr, const fmi3UInt64 counters[],
                                const fmi3UInt64 resolutions[]) {
    return refuse(instance, "fmi3SetShiftFraction", NO_EVENTS);
}
fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clock,
                                      fmi3Float64 activationTime) {
    return refuse(instance, "fmi3ActivateModelPartition", "no scheduled execution");
}

/* The dependencies are in the model description's ModelStructure. */
#define IN_MODEL_DESCRIPTION "its dependencies are declared in the model description"
fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference vr,
                                               size_t* n) {
    return refuse(instance, "fmi3GetNumberOfVariableDependencies", IN_MODEL_DESCRIPTION);
}
fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[],
                                       fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind kinds[], size_t n) {
    return refuse(instance, "fmi3GetVariableDependencies", IN_MODEL_DESCRIPTION);
}

/* ----------------------------------------------------------- FMU state */
fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState* state) {
    FORWARD(inner_fmi3GetFMUState(S->inner, state));
}
fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState state) {
    FORWARD_AND_STOP_HOLDING(inner_fmi3SetFMUState(S->inner, state));
}
fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState* state) {
    FORWARD(inner_fmi3FreeFMUState(S->inner, state));
}
#define NO_SERIALIZING "its states hold Python objects: canSerializeFMUState is false"
fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState state, size_t* size) {
    return refuse(instance, "fmi3SerializedFMUStateSize", NO_SERIALIZING);
}
fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState state, fmi3Byte bytes[],
                                 size_t size) {
    return refuse(instance, "fmi3SerializeFMUState", NO_SERIALIZING);
}
fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte bytes[], size_t size,
                                   fmi3FMUState* state) {
    return refuse(instance, "fmi3DeserializeFMUState", NO_SERIALIZING);
}

/* ---------------------------------------------------------- derivatives */
#define NO_DERIVATIVES "it provides no derivatives"
fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference u[],
                                        size_t nu, const fmi3ValueReference k[], size_t nk,
                                        const fmi3Float64 seed[], size_t ns,
                                        fmi3Float64 sensitivity[], size_t nsens) {
    return refuse(instance, "fmi3GetDirectionalDerivative", NO_DERIVATIVES);
}
fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference u[],
                                    size_t nu, const fmi3ValueReference k[], size_t nk,
                                    const fmi3Float64 seed[], size_t ns,
                                    fmi3Float64 sensitivity[], size_t nsens) {
    return refuse(instance, "fmi3GetAdjointDerivative", NO_DERIVATIVES);
}
fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference vr[],
                                    size_t nvr, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues) {
    return refuse(instance, "fmi3GetOutputDerivatives", "maxOutputDerivativeOrder is 0");
}

/* ------------------------------------------------------- model exchange */
#define NO_ME "co-simulation only"
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    return refuse(instance, "fmi3EnterContinuousTimeMode", NO_ME);
}
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSet,
                                       fmi3Boolean* enterEventMode,
                                       fmi3Boolean* terminateSimulation) {
    return refuse(instance, "fmi3CompletedIntegratorStep", NO_ME);
}
fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    return refuse(instance, "fmi3SetTime", NO_ME);
}
fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 x[], size_t n) {
    return refuse(instance, "fmi3SetContinuousStates", NO_ME);
}
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 dx[],
                                             size_t n) {
    return refuse(instance, "fmi3GetContinuousStateDerivatives", NO_ME);
}
fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 z[], size_t n) {
    return refuse(instance, "fmi3GetEventIndicators", NO_ME);
}
fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 x[], size_t n) {
    return refuse(instance, "fmi3GetContinuousStates", NO_ME);
}
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t n) {
    return refuse(instance, "fmi3GetNominalsOfContinuousStates", NO_ME);
}
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t* n) {
    return refuse(instance, "fmi3GetNumberOfEventIndicators", NO_ME);
}
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t* n) {
    return refuse(instance, "fmi3GetNumberOfContinuousStates", NO_ME);
}
