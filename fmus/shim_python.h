/*
 * What both status shims (status_shim.c for FMI 2.0, status_shim3.c for FMI 3.0) do
 * with Python: find and load it in a host that is not a Python process, and the fast
 * path of the per-step calls. Included once by each; the includer defines before it
 *
 *   Shim                    its instance, with the fields `struct FastPath* fast`
 *                           and `char* name`;
 *   shim_say(s, status, category, text)   log through the instance's logger;
 *   settle(s, status)       the status of a call, raised to an error when one was logged;
 *   PYTHON_RECORD, LIBPYTHON_VARIABLE     the record's file name and the override;
 *   SHIM_GET_CALL, SHIM_STEP_CALL         its standard's names of the Real get and the step.
 *
 * Statuses are FMI's (the same codes in both standards): SHIM_OK ... SHIM_FATAL.
 * Values are doubles and value references unsigned ints in both.
 */
#ifndef FLEXLINK_SHIM_PYTHON_H
#define FLEXLINK_SHIM_PYTHON_H

#include <ctype.h>
#include <dlfcn.h>
#include <math.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

enum { SHIM_OK = 0, SHIM_WARNING = 1, SHIM_DISCARD = 2, SHIM_ERROR = 3, SHIM_FATAL = 4 };
typedef unsigned int ShimVR;

/* ------------------------------------------------------------- finding Python
 * A Python host has libpython in the process; any other host has not. Then the
 * libpython named by FLEXLINK_LIBPYTHON, else the one the FMU records, is loaded
 * with its symbols global, so that pythonfmu's runtime and the extension modules
 * of numpy and scipy find them. While that Python starts (in the runtime's first
 * instantiation) PYTHONPATH holds the host's own value first, then the recorded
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
static void read_record(const char* resources) {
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

static int load_python(const char* resources) {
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
static void add_recorded_path(const char* resources) {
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
    Py_ssize (*tuple_size)(PyObj*);
    PyObj* (*tuple_get)(PyObj*, Py_ssize);     /* borrowed */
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
    PYSYM(tuple_size, "PyTuple_Size") PYSYM(tuple_get, "PyTuple_GetItem")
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
    ShimVR inputs[INPUTS_MAX];
    size_t n_inputs;
    int holding;     /* step complete: setting Real inputs may be held */
    ShimVR held_vr[HELD_MAX];
    double held_value[HELD_MAX];
    size_t n_held;
    ShimVR last_vr[HELD_MAX]; /* the last Real get's list, kept as objects */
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
        long level = status ? py.long_as(status) : SHIM_ERROR;
        if (py.err_occurred()) py.err_clear();
        shim_say(s, (int)level, category_text ? category_text : "",
                 msg_text ? msg_text : "(a message that is not text)");
        if (msg) py.decref(msg);
        if (category) py.decref(category);
        if (status) py.decref(status);
    }
    py.list_set_slice(queue, 0, n, NULL);
}

/* An exception that crossed the slave's guard (a bug): pythonfmu answers a fatal status. */
static int python_failed(Shim* s, const char* call) {
    PyObj *type = NULL, *value = NULL, *trace = NULL;
    py.err_fetch(&type, &value, &trace);
    PyObj* text = value ? py.str(value) : NULL;
    const char* what = text ? py.utf8(text, NULL) : NULL;
    if (py.err_occurred()) py.err_clear();
    char said[8192];
    snprintf(said, sizeof(said), "%s: an exception crossed the slave's guard: %s", call,
             what ? what : "(unknown)");
    shim_say(s, SHIM_FATAL, "logStatusFatal", said);
    if (text) py.decref(text);
    if (type) py.decref(type);
    if (value) py.decref(value);
    if (trace) py.decref(trace);
    s->fast->holding = 0;
    return SHIM_FATAL;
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

/* The value references of a Real get as a list (the last call's, reused). */
static PyObj* get_list(FastPath* f, const ShimVR vr[], size_t n) {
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
static int fast_get(Shim* s, const ShimVR vr[], size_t n, double v[]) {
    FastPath* f = s->fast;
    PyObj* args[3] = {NULL, NULL, NULL};
    if (!held_lists(f, &args[0], &args[1])) return python_failed(s, SHIM_GET_CALL);
    if (n) {
        args[2] = get_list(f, vr, n);
    } else {
        args[2] = py.none;
        py.incref(py.none);
    }
    PyObj* result = args[2] ? call_slave(f->get, args, 3) : NULL;
    for (int i = 0; i < 3; i++) if (args[i]) py.decref(args[i]);
    if (!result) return python_failed(s, SHIM_GET_CALL);
    int status = SHIM_OK;
    if (n) {
        /* a tuple from the short way of a list read at every step, a list otherwise */
        Py_ssize size = py.tuple_size(result);
        int tuple = size >= 0;
        if (!tuple) {
            py.err_clear();
            size = py.list_size(result);
        }
        if (size != (Py_ssize)n) {
            py.decref(result);
            if (py.err_occurred()) py.err_clear();
            shim_say(s, SHIM_FATAL, "logStatusFatal",
                     SHIM_GET_CALL ": the slave returned a list of the wrong length");
            return SHIM_FATAL;
        }
        for (size_t i = 0; i < n; i++)
            v[i] = py.float_as(tuple ? py.tuple_get(result, (Py_ssize)i)
                                     : py.list_get(result, (Py_ssize)i));
        if (py.err_occurred()) {
            py.decref(result);
            return python_failed(s, SHIM_GET_CALL);
        }
    }
    py.decref(result);
    drain_log(s);
    status = settle(s, status);
    if (status >= SHIM_ERROR) f->holding = 0;
    return status;
}

static int fast_step(Shim* s, double t, double h) {
    FastPath* f = s->fast;
    PyObj* args[4] = {NULL, NULL, py.float_new(t), py.float_new(h)};
    PyObj* result = NULL;
    if (held_lists(f, &args[0], &args[1]) && args[2] && args[3])
        result = call_slave(f->step, args, 4);
    for (int i = 0; i < 4; i++) if (args[i]) py.decref(args[i]);
    if (!result) return python_failed(s, SHIM_STEP_CALL);
    int ok = py.is_true(result);
    py.decref(result);
    drain_log(s);
    int status = settle(s, ok > 0 ? SHIM_OK : SHIM_DISCARD);
    f->holding = status == SHIM_OK;
    return status;
}

/* Hand the held values over before a call that goes through pythonfmu's runtime. */
static int flush_held(Shim* s) {
    if (!s->fast || !s->fast->n_held) return SHIM_OK;
    int gil = enter_python();
    int status = fast_get(s, NULL, 0, NULL);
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

/* Take the slave this thread's instantiation (or reset) just made: its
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
    if (slave && slave != py.none) detach(s); /* a new slave (a reset makes one) */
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
            f->inputs[i] = (ShimVR)py.long_as(py.list_get(inputs, i));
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

/* May a Real set of (vr, n, v) be held? Finite values into Real inputs, step complete. */
static int can_hold(const FastPath* f, const ShimVR vr[], size_t n, const double v[]) {
    if (!f->holding || !vr || !v || f->n_held + n > HELD_MAX) return 0;
    for (size_t i = 0; i < n; i++) {
        if (!isfinite(v[i])) return 0; /* the slave refuses it at once, by the slow way */
        size_t j = 0;
        while (j < f->n_inputs && f->inputs[j] != vr[i]) j++;
        if (j == f->n_inputs) return 0;
    }
    return 1;
}


#endif /* FLEXLINK_SHIM_PYTHON_H */
