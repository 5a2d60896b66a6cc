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

/* ------------------------------------------------------------- finding Python
 * A Python host has libpython in the process; any other host has not. Then the
 * libpython named by FLEXLINK_LIBPYTHON, else the one the FMU records, is loaded
 * with its symbols global, so that pythonfmu's runtime and the extension modules
 * of numpy and scipy find them. While that Python starts (in the runtime's first
 * fmi2Instantiate) PYTHONPATH holds the host's own value first, then the recorded
 * site-packages, added only when the loaded Python has the recorded version (a
 * venv's packages are not on the path of the Python it was made from; another
 * version's compiled modules would not import). PYTHONHOME, unless the host set it,
 * is the recorded prefix when the recorded libpython is the one loaded: an embedded
 * Python otherwise looks for its standard library beside the first `python3` on the
 * host's PATH, which may be another installation (another patch release's stdlib and
 * lib-dynload do not fit this libpython: "No module named 'math'"). The environment
 * is restored once Python has read it.
 */
typedef struct {
    int read;              /* 1: looked for (found or not) */
    int found;
    char file[4096];       /* where it was found, or last looked for */
    char version[32];      /* "3.11" */
    char libpython[4096];  /* empty: the building Python had no shared libpython */
    char pythonpath[16384];
    char home[8192];       /* the building Python's PYTHONHOME: prefix[:exec_prefix] */
} PythonRecord;

static PythonRecord record;
static pthread_mutex_t start_lock = PTHREAD_MUTEX_INITIALIZER; /* until Python runs */

/* The local path of a file: URI (file:///p, file:/p, file://localhost/p), percent-decoded. */
static int uri_path(const char* uri, char* out, size_t size) {
    if (!uri || strncmp(uri, "file:", 5)) return 0;
    const char* p = uri + 5;
    if (!strncmp(p, "//localhost/", 12)) p += 11;
    else if (!strncmp(p, "///", 3)) p += 2;
    else if (p[0] == '/' && p[1] == '/') return 0; /* a file on another host */
    if (*p != '/') return 0;
    size_t n = 0;
    for (; *p && n + 1 < size; p++) {
        if (p[0] == '%' && isxdigit((unsigned char)p[1]) && isxdigit((unsigned char)p[2])) {
            char hex[3] = {p[1], p[2], 0};
            out[n++] = (char)strtol(hex, NULL, 16);
            p += 2;
        } else {
            out[n++] = *p;
        }
    }
    out[n] = 0;
    return !*p;
}

static int read_record_file(const char* path) {
    FILE* f = fopen(path, "r");
    if (!f) return 0;
    char* line = NULL;
    size_t cap = 0;
    ssize_t len;
    while ((len = getline(&line, &cap, f)) >= 0) {
        while (len > 0 && (line[len - 1] == '\n' || line[len - 1] == '\r')) line[--len] = 0;
        char* value = strchr(line, '=');
        if (line[0] == '#' || !value) continue;
        *value++ = 0;
        if (!strcmp(line, "version")) snprintf(record.version, sizeof(record.version), "%s", value);
        else if (!strcmp(line, "libpython"))
            snprintf(record.libpython, sizeof(record.libpython), "%s", value);
        else if (!strcmp(line, "pythonpath"))
            snprintf(record.pythonpath, sizeof(record.pythonpath), "%s", value);
        else if (!strcmp(line, "home"))
            snprintf(record.home, sizeof(record.home), "%s", value);
    }
    free(line);
    fclose(f);
    return 1;
}

/* The record: in the folder of the host's resources URI, else in the FMU's resources/
 * beside binaries/ (found from this binary's own path). */
static void read_record(fmi2String resources) {
    if (record.read) return;
    record.read = 1;
    char dir[4096];
    if (uri_path(resources, dir, sizeof(dir))) {
        size_t n = strlen(dir);
        while (n > 1 && dir[n - 1] == '/') dir[--n] = 0;
        snprintf(record.file, sizeof(record.file), "%s/%s", dir, PYTHON_RECORD);
        if ((record.found = read_record_file(record.file))) return;
    }
    Dl_info info;
    if (!dladdr((void*)&read_record, &info) || !info.dli_fname) return;
    snprintf(dir, sizeof(dir), "%s", info.dli_fname);
    for (int up = 0; up < 3; up++) { /* <fmu>/binaries/linux64/<model>.so -> <fmu> */
        char* slash = strrchr(dir, '/');
        if (!slash) return;
        *slash = 0;
    }
    snprintf(record.file, sizeof(record.file), "%s/resources/%s", dir, PYTHON_RECORD);
    record.found = read_record_file(record.file);
}

static int python_in_process(void) { return dlsym(RTLD_DEFAULT, "Py_IsInitialized") != NULL; }

static int python_running(void) {
    int (*initialized)(void) = (int (*)(void))dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    return initialized && initialized();
}

/* Load a libpython with its symbols global; 0 and why in `why` if it cannot be or is none. */
static int load_libpython(const char* path, char* why, size_t size) {
    void* lib = dlopen(path, RTLD_NOW | RTLD_GLOBAL);
    if (!lib) {
        const char* error = dlerror();
        snprintf(why, size, "%s", error ? error : "cannot be loaded");
        return 0;
    }
    if (!dlsym(lib, "Py_IsInitialized")) {
        snprintf(why, size, "it loads but is not a libpython (no Py_IsInitialized)");
        dlclose(lib);
        return 0;
    }
    return 1;
}

/* Python's symbols in the process: 1 if they are (loaded here if need be); else 0, and
 * what was tried in python_error. The caller holds start_lock (Python is not running). */
static char python_error[6144];
/* 1 once this binary has loaded the recorded libpython (directly or as the override). */
static int loaded_recorded = 0;

static int same_file(const char* a, const char* b) {
    char ra[4096], rb[4096];
    return realpath(a, ra) && realpath(b, rb) && !strcmp(ra, rb);
}

static int load_python(fmi2String resources) {
    if (python_in_process()) return 1;
    read_record(resources);
    const char* chosen = getenv(LIBPYTHON_VARIABLE);
    char first[2048], second[3072], why[512];
    if (chosen && *chosen) {
        if (load_libpython(chosen, why, sizeof(why))) {
            loaded_recorded = record.libpython[0] && same_file(chosen, record.libpython);
            return 1;
        }
        snprintf(first, sizeof(first), "%s=%.1024s: %s", LIBPYTHON_VARIABLE, chosen, why);
    } else {
        snprintf(first, sizeof(first), "%s is not set", LIBPYTHON_VARIABLE);
    }
    if (record.libpython[0]) {
        if (load_libpython(record.libpython, why, sizeof(why))) {
            loaded_recorded = 1;
            return 1;
        }
        snprintf(second, sizeof(second), "the libpython the FMU was built with, %.1024s (%.1024s): %s",
                 record.libpython, record.file, why);
    } else if (record.found) {
        snprintf(second, sizeof(second), "the Python the FMU was built with had no shared "
                 "libpython (%.1024s)", record.file);
    } else {
        snprintf(second, sizeof(second), "the FMU's record of the Python it was built with is "
                 "missing (%.1024s)", record.file[0] ? record.file : PYTHON_RECORD);
    }
    snprintf(python_error, sizeof(python_error), "%s; %s", first, second);
    return 0;
}

static char* saved_path = NULL;
static int path_changed = 0, path_existed = 0, home_changed = 0;
/* For a failed import's message: what was put on the path, or why nothing was. */
static char path_note[sizeof(record.pythonpath) + 256] = "";

/* Before the runtime starts Python: the recorded site-packages after the host's
 * PYTHONPATH, for a Python of the recorded version. The caller holds start_lock and
 * calls restore_path after. */
static void add_recorded_path(fmi2String resources) {
    if (!python_in_process() || python_running()) return;
    read_record(resources);
    if (loaded_recorded && record.home[0] && !getenv("PYTHONHOME"))
        home_changed = setenv("PYTHONHOME", record.home, 1) == 0;
    if (!record.pythonpath[0]) {
        snprintf(path_note, sizeof(path_note), "the FMU records no site-packages (%.1024s)",
                 record.file[0] ? record.file : PYTHON_RECORD);
        return;
    }
    const char* (*version)(void) = (const char* (*)(void))dlsym(RTLD_DEFAULT, "Py_GetVersion");
    const char* loaded = version ? version() : NULL;
    size_t n = strlen(record.version);
    if (!loaded || !n || strncmp(loaded, record.version, n) || loaded[n] != '.') {
        char short_version[32] = "";
        if (loaded) sscanf(loaded, "%31s", short_version);
        snprintf(path_note, sizeof(path_note), "the site-packages of the Python %s the FMU "
                 "was built with were not added to the path of this Python %s",
                 record.version, short_version[0] ? short_version : "(of unknown version)");
        return;
    }
    const char* old = getenv("PYTHONPATH");
    size_t size = (old ? strlen(old) + 1 : 0) + strlen(record.pythonpath) + 1;
    char* value = (char*)malloc(size);
    if (!value) return;
    snprintf(value, size, "%s%s%s", old && *old ? old : "", old && *old ? ":" : "",
             record.pythonpath);
    path_existed = old != NULL;
    saved_path = old ? strdup(old) : NULL;
    if (setenv("PYTHONPATH", value, 1) == 0) {
        path_changed = 1;
        snprintf(path_note, sizeof(path_note), "the FMU added the site-packages it was built "
                 "with, %s", record.pythonpath);
    }
    free(value);
}

static void restore_path(void) {
    if (home_changed) unsetenv("PYTHONHOME");
    home_changed = 0;
    if (path_changed) {
        if (path_existed && saved_path) setenv("PYTHONPATH", saved_path, 1);
        else unsetenv("PYTHONPATH");
    }
    free(saved_path);
    saved_path = NULL;
    path_changed = path_existed = 0;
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

/* ------------------------------------------------------------------ fast path
 * CPython's functions are looked up in the process (RTLD_DEFAULT) once
 * pythonfmu's runtime has loaded, which needs them there too: this binary
 * neither links to libpython nor depends on one Python version's headers, and
 * uses only functions of the stable ABI (plus PyThreadState_DeleteCurrent, and
 * PyObject_Vectorcall and Py_IsFinalizing or _Py_IsFinalizing when the Python
 * has them). Objects are opaque pointers; reference counts change only
 * through Py_IncRef and Py_DecRef.
 */
typedef struct PyObj PyObj;
typedef long Py_ssize;

static struct {
    int loaded; /* 1: all found, -1: not available */
    int (*is_initialized)(void);
    int (*gil_ensure)(void);
    void (*gil_release)(int);
    void (*incref)(PyObj*);
    void (*decref)(PyObj*);
    PyObj* (*list_new)(Py_ssize);
    int (*list_set)(PyObj*, Py_ssize, PyObj*); /* steals the item */
    PyObj* (*list_get)(PyObj*, Py_ssize);      /* borrowed */
    Py_ssize (*list_size)(PyObj*);
    int (*list_set_slice)(PyObj*, Py_ssize, Py_ssize, PyObj*);
    PyObj* (*tuple_new)(Py_ssize);
    int (*tuple_set)(PyObj*, Py_ssize, PyObj*);
    PyObj* (*float_new)(double);
    double (*float_as)(PyObj*);
    PyObj* (*long_new)(unsigned long);
    long (*long_as)(PyObj*);
    PyObj* (*call)(PyObj*, PyObj*);
    PyObj* (*vectorcall)(PyObj*, PyObj* const*, size_t, PyObj*);
    PyObj* (*getattr)(PyObj*, const char*);
    PyObj* (*sys_get)(const char*);       /* borrowed */
    PyObj* (*dict_get)(PyObj*, PyObj*);   /* borrowed */
    int (*dict_del)(PyObj*, PyObj*);
    PyObj* (*weakref_get)(PyObj*);        /* borrowed */
    unsigned long (*thread_id)(void);
    int (*is_true)(PyObj*);
    PyObj* (*err_occurred)(void);
    void (*err_fetch)(PyObj**, PyObj**, PyObj**);
    void (*err_clear)(void);
    PyObj* (*str)(PyObj*);
    const char* (*utf8)(PyObj*, Py_ssize*);
    void* (*this_thread_state)(void);
    void* (*save_thread)(void);
    void (*restore_thread)(void*);
    void (*clear_thread_state)(void*);
    void (*delete_current)(void);
    int (*is_finalizing)(void); /* optional */
    PyObj* none;
} py;

static void make_kept_key(void);

static int load_python_api(void) {
    if (py.loaded) return py.loaded > 0;
    py.loaded = -1;
#define PYSYM(field, name) *(void**)(&py.field) = dlsym(RTLD_DEFAULT, name); if (!py.field) return 0;
    PYSYM(is_initialized, "Py_IsInitialized") PYSYM(gil_ensure, "PyGILState_Ensure")
    PYSYM(gil_release, "PyGILState_Release") PYSYM(incref, "Py_IncRef") PYSYM(decref, "Py_DecRef")
    PYSYM(list_new, "PyList_New") PYSYM(list_set, "PyList_SetItem") PYSYM(list_get, "PyList_GetItem")
    PYSYM(list_size, "PyList_Size") PYSYM(list_set_slice, "PyList_SetSlice")
    PYSYM(tuple_new, "PyTuple_New") PYSYM(tuple_set, "PyTuple_SetItem")
    PYSYM(float_new, "PyFloat_FromDouble") PYSYM(float_as, "PyFloat_AsDouble")
    PYSYM(long_new, "PyLong_FromUnsignedLong") PYSYM(long_as, "PyLong_AsLong")
    PYSYM(call, "PyObject_CallObject") PYSYM(getattr, "PyObject_GetAttrString")
    PYSYM(sys_get, "PySys_GetObject") PYSYM(dict_get, "PyDict_GetItem")
    PYSYM(dict_del, "PyDict_DelItem") PYSYM(weakref_get, "PyWeakref_GetObject")
    PYSYM(thread_id, "PyThread_get_thread_ident") PYSYM(is_true, "PyObject_IsTrue")
    PYSYM(err_occurred, "PyErr_Occurred") PYSYM(err_fetch, "PyErr_Fetch")
    PYSYM(err_clear, "PyErr_Clear") PYSYM(str, "PyObject_Str")
    PYSYM(utf8, "PyUnicode_AsUTF8AndSize") PYSYM(none, "_Py_NoneStruct")
    PYSYM(this_thread_state, "PyGILState_GetThisThreadState")
    PYSYM(save_thread, "PyEval_SaveThread")
    PYSYM(restore_thread, "PyEval_RestoreThread") PYSYM(clear_thread_state, "PyThreadState_Clear")
    PYSYM(delete_current, "PyThreadState_DeleteCurrent")
#undef PYSYM
    *(void**)(&py.vectorcall) = dlsym(RTLD_DEFAULT, "PyObject_Vectorcall"); /* optional */
    *(void**)(&py.is_finalizing) = dlsym(RTLD_DEFAULT, "Py_IsFinalizing"); /* 3.13 */
    if (!py.is_finalizing) *(void**)(&py.is_finalizing) = dlsym(RTLD_DEFAULT, "_Py_IsFinalizing");
    py.loaded = 1;
    make_kept_key();
    return 1;
}

/* ---------------------------------------------------------------- host threads
 * The fast path enters Python with PyGILState_Ensure. In a thread Python did not
 * start, Ensure makes a thread state and the matching Release frees it, with its
 * frame stack (an mmap and a munmap): six times a step for a libcosim run of the
 * default loop, a third of its time. The first fast call in such a thread keeps
 * one instead (Ensure, then SaveThread: its count stays at 1, so later
 * Ensure/Release pairs only count). When the thread ends, a thread-specific-data
 * destructor frees it in that thread, the one place CPython allows (from 3.12 on,
 * freeing another thread's state unbinds the caller's own): it takes the GIL once
 * more, so a host must not join such a thread while it holds the GIL itself (no
 * C master does; a Python one calls through ctypes, which releases it). Once
 * Python is finalizing, or has been, the destructor leaves the state to it.
 * Before Python is finalized or this library unloaded (reset_python_state) the
 * key is deleted, so no destructor runs later.
 */
static pthread_key_t kept_key;
static int kept_key_made = 0; /* 1: made, 0: not (yet), -1: deleted */
static pthread_once_t kept_once = PTHREAD_ONCE_INIT;

static void thread_ended(void* state) {
    if (!py.is_initialized() || (py.is_finalizing && py.is_finalizing())) return;
    /* glibc has cleared CPython's own key of this thread by now, so Release would
     * not find the state: clear and free it as the current one. */
    py.restore_thread(state);
    py.clear_thread_state(state);
    py.delete_current(); /* releases the GIL */
}

static void make_key_once(void) {
    if (pthread_key_create(&kept_key, thread_ended) == 0) kept_key_made = 1;
}

static void make_kept_key(void) { pthread_once(&kept_once, make_key_once); }

static void forget_kept_states(void) {
    if (kept_key_made == 1) {
        pthread_key_delete(kept_key);
        kept_key_made = -1;
    }
}

/* PyGILState_Ensure for a fast call; a thread without a Python thread state keeps one. */
static int enter_python(void) {
    if (kept_key_made == 1 && !py.this_thread_state()) {
        py.gil_ensure();
        void* state = py.save_thread();
        if (pthread_setspecific(kept_key, state) != 0) {
            /* its end could not be seen: free it now, as without keeping */
            py.restore_thread(state);
            py.gil_release(1 /* PyGILState_UNLOCKED */);
        }
    }
    return py.gil_ensure();
}

#define HELD_MAX 64   /* input values held between two calls into Python */
#define INPUTS_MAX 64 /* Real inputs an FMU may have for the fast path */

typedef struct FastPath {
    PyObj* slave;
    PyObj* get;      /* slave._fast_get(vrs, values, out_vrs) -> list | None */
    PyObj* step;     /* slave._fast_step(vrs, values, t, h) -> bool */
    PyObj* log_queue;
    fmi2ValueReference inputs[INPUTS_MAX];
    size_t n_inputs;
    int holding;     /* step complete: fmi2SetReal of inputs may be held */
    fmi2ValueReference held_vr[HELD_MAX];
    fmi2Real held_value[HELD_MAX];
    size_t n_held;
    fmi2ValueReference last_vr[HELD_MAX]; /* the last fmi2GetReal's list, kept as objects */
    size_t n_last;
    PyObj* last_list;
} FastPath;

static PyObj* call_slave(PyObj* method, PyObj* const* args, size_t n) {
    if (py.vectorcall) return py.vectorcall(method, args, n, NULL);
    PyObj* tuple = py.tuple_new((Py_ssize)n);
    if (!tuple) return NULL;
    for (size_t i = 0; i < n; i++) {
        py.incref(args[i]);
        py.tuple_set(tuple, (Py_ssize)i, args[i]);
    }
    PyObj* result = py.call(method, tuple);
    py.decref(tuple);
    return result;
}

/* Hand the slave's queued messages to the shim's logger, as pythonfmu's runtime does. */
static void drain_log(Shim* s) {
    PyObj* queue = s->fast->log_queue;
    Py_ssize n = py.list_size(queue);
    if (n <= 0) return;
    for (Py_ssize i = 0; i < n; i++) {
        PyObj* item = py.list_get(queue, i);
        PyObj* msg = py.getattr(item, "msg");
        PyObj* category = py.getattr(item, "category");
        PyObj* status = py.getattr(item, "status");
        const char* msg_text = msg ? py.utf8(msg, NULL) : NULL;
        const char* category_text = category && category != py.none ? py.utf8(category, NULL) : "";
        long level = status ? py.long_as(status) : fmi2Error;
        if (py.err_occurred()) py.err_clear();
        shim_logger(s, s->name, (fmi2Status)level, category_text ? category_text : "",
                    "%s", msg_text ? msg_text : "(a message that is not text)");
        if (msg) py.decref(msg);
        if (category) py.decref(category);
        if (status) py.decref(status);
    }
    py.list_set_slice(queue, 0, n, NULL);
}

/* An exception that crossed the slave's guard (a bug): pythonfmu answers fmi2Fatal. */
static fmi2Status python_failed(Shim* s, const char* call) {
    PyObj *type = NULL, *value = NULL, *trace = NULL;
    py.err_fetch(&type, &value, &trace);
    PyObj* text = value ? py.str(value) : NULL;
    const char* what = text ? py.utf8(text, NULL) : NULL;
    if (py.err_occurred()) py.err_clear();
    shim_logger(s, s->name, fmi2Fatal, "logStatusFatal", "%s: an exception crossed the slave's "
                "guard: %s", call, what ? what : "(unknown)");
    if (text) py.decref(text);
    if (type) py.decref(type);
    if (value) py.decref(value);
    if (trace) py.decref(trace);
    s->fast->holding = 0;
    return fmi2Fatal;
}

/* The held input values as two new lists (None, None when there are none). */
static int held_lists(FastPath* f, PyObj** vrs, PyObj** values) {
    if (!f->n_held) {
        *vrs = *values = py.none;
        py.incref(py.none);
        py.incref(py.none);
        return 1;
    }
    *vrs = py.list_new((Py_ssize)f->n_held);
    *values = py.list_new((Py_ssize)f->n_held);
    if (!*vrs || !*values) return 0;
    for (size_t i = 0; i < f->n_held; i++) {
        py.list_set(*vrs, (Py_ssize)i, py.long_new(f->held_vr[i]));
        py.list_set(*values, (Py_ssize)i, py.float_new(f->held_value[i]));
    }
    f->n_held = 0;
    return 1;
}

/* The value references of an fmi2GetReal as a list (the last call's, reused). */
static PyObj* get_list(FastPath* f, const fmi2ValueReference vr[], size_t n) {
    if (f->last_list && n == f->n_last && !memcmp(vr, f->last_vr, n * sizeof(*vr))) {
        py.incref(f->last_list);
        return f->last_list;
    }
    PyObj* list = py.list_new((Py_ssize)n);
    if (!list) return NULL;
    for (size_t i = 0; i < n; i++) py.list_set(list, (Py_ssize)i, py.long_new(vr[i]));
    if (n <= HELD_MAX) {
        if (f->last_list) py.decref(f->last_list);
        memcpy(f->last_vr, vr, n * sizeof(*vr));
        f->n_last = n;
        f->last_list = list;
        py.incref(list);
    }
    return list;
}

/* _fast_get(held vrs, held values, vrs): hand over the held inputs, read vrs into v
 * (n == 0: hand them over only). The caller holds the GIL. */
static fmi2Status fast_get(Shim* s, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    FastPath* f = s->fast;
    PyObj* args[3] = {NULL, NULL, NULL};
    if (!held_lists(f, &args[0], &args[1])) return python_failed(s, "fmi2GetReal");
    if (n) {
        args[2] = get_list(f, vr, n);
    } else {
        args[2] = py.none;
        py.incref(py.none);
    }
    PyObj* result = args[2] ? call_slave(f->get, args, 3) : NULL;
    for (int i = 0; i < 3; i++) if (args[i]) py.decref(args[i]);
    if (!result) return python_failed(s, "fmi2GetReal");
    fmi2Status status = fmi2OK;
    if (n) {
        if (py.list_size(result) != (Py_ssize)n) {
            py.decref(result);
            if (py.err_occurred()) py.err_clear();
            shim_logger(s, s->name, fmi2Fatal, "logStatusFatal",
                        "fmi2GetReal: the slave returned a list of the wrong length");
            return fmi2Fatal;
        }
        for (size_t i = 0; i < n; i++) v[i] = py.float_as(py.list_get(result, (Py_ssize)i));
        if (py.err_occurred()) {
            py.decref(result);
            return python_failed(s, "fmi2GetReal");
        }
    }
    py.decref(result);
    drain_log(s);
    status = settle(s, status);
    if (status >= fmi2Error) f->holding = 0;
    return status;
}

static fmi2Status fast_step(Shim* s, fmi2Real t, fmi2Real h) {
    FastPath* f = s->fast;
    PyObj* args[4] = {NULL, NULL, py.float_new(t), py.float_new(h)};
    PyObj* result = NULL;
    if (held_lists(f, &args[0], &args[1]) && args[2] && args[3])
        result = call_slave(f->step, args, 4);
    for (int i = 0; i < 4; i++) if (args[i]) py.decref(args[i]);
    if (!result) return python_failed(s, "fmi2DoStep");
    int ok = py.is_true(result);
    py.decref(result);
    drain_log(s);
    fmi2Status status = settle(s, ok > 0 ? fmi2OK : fmi2Discard);
    f->holding = status == fmi2OK;
    return status;
}

/* Hand the held values over before a call that goes through pythonfmu's runtime. */
static fmi2Status flush_held(Shim* s) {
    if (!s->fast || !s->fast->n_held) return fmi2OK;
    int gil = enter_python();
    fmi2Status status = fast_get(s, NULL, 0, NULL);
    py.gil_release(gil);
    return status;
}

static void detach(Shim* s) {
    FastPath* f = s->fast;
    if (!f) return;
    s->fast = NULL;
    if (py.is_initialized()) {
        int gil = py.gil_ensure();
        PyObj* refs[] = {f->slave, f->get, f->step, f->log_queue, f->last_list};
        for (size_t i = 0; i < sizeof(refs) / sizeof(refs[0]); i++) if (refs[i]) py.decref(refs[i]);
        py.gil_release(gil);
    }
    free(f);
}

/* Take the slave this thread's fmi2Instantiate (or fmi2Reset) just made: its
 * __init__ leaves a weak reference in sys._flexlink_fmu_ports[thread id]. */
static void attach(Shim* s) {
    const char* off = getenv("FLEXLINK_FMU_FAST_PATH");
    if ((off && !strcmp(off, "0")) || !load_python_api() || !py.is_initialized()) return;
    int gil = py.gil_ensure();
    PyObj* ports = py.sys_get("_flexlink_fmu_ports");
    PyObj* key = ports ? py.long_new(py.thread_id()) : NULL;
    PyObj* ref = key ? py.dict_get(ports, key) : NULL;
    PyObj* slave = ref ? py.weakref_get(ref) : NULL;
    FastPath* f = NULL;
    if (slave && slave != py.none) detach(s); /* a new slave (fmi2Reset makes one) */
    if (slave && slave != py.none && (f = (FastPath*)calloc(1, sizeof(FastPath)))) {
        f->slave = slave;
        py.incref(slave);
        f->get = py.getattr(slave, "_fast_get");
        f->step = py.getattr(slave, "_fast_step");
        f->log_queue = py.getattr(slave, "log_queue");
        PyObj* inputs = py.getattr(slave, "_fast_inputs");
        Py_ssize n = inputs ? py.list_size(inputs) : -1;
        int usable = f->get && f->step && f->log_queue && n >= 0 && n <= INPUTS_MAX;
        for (Py_ssize i = 0; usable && i < n; i++)
            f->inputs[i] = (fmi2ValueReference)py.long_as(py.list_get(inputs, i));
        f->n_inputs = usable ? (size_t)n : 0;
        if (inputs) py.decref(inputs);
        if (py.err_occurred()) {
            py.err_clear();
            usable = 0;
        }
        if (usable) {
            s->fast = f;
            f = NULL;
        }
    }
    if (ref) py.dict_del(ports, key);
    if (key) py.decref(key);
    if (py.err_occurred()) py.err_clear();
    py.gil_release(gil);
    if (f) { /* not usable: everything stays with pythonfmu's runtime */
        s->fast = f;
        detach(s);
    }
}

/* May fmi2SetReal(vr, n, v) be held? Finite values into Real inputs, step complete. */
static int can_hold(const FastPath* f, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    if (!f->holding || !vr || !v || f->n_held + n > HELD_MAX) return 0;
    for (size_t i = 0; i < n; i++) {
        if (!isfinite(v[i])) return 0; /* the slave refuses it at once, by the slow way */
        size_t j = 0;
        while (j < f->n_inputs && f->inputs[j] != vr[i]) j++;
        if (j == f->n_inputs) return 0;
    }
    return 1;
}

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
