/* ltvmpc._stepcall: the Python side of the native controller step (ltvmpc/native_step.py) as one call of a
 * CPython extension function instead of NumPy slicing, a ctypes call and three array copies.
 *
 * NumPy arrays are read and made through NumPy's C API: an argument that is a NumPy array (not a subclass)
 * is read from the array's own fields (data, dims, flags, dtype), and the plan's arrays are new arrays
 * filled by memcpy. Both run a small part of the code that the buffer protocol and ndarray.copy() run (which
 * look up and format the buffer's description, parse the copy's arguments and pick a dtype transfer
 * function), and a step that starts with cold caches reloads all of the code it runs (`python -m
 * solvers_bench speed` reports the Python part of such steps in paced_steps and block_starts). Any other
 * object goes through the buffer protocol.
 *
 * A StepCall holds the buffers of one controller's NativeStep (the step data vector v, the plan buffers the
 * native call writes) and the address of ltvmpc_native_step in the controller's solver library. Calling it
 * with (t0, x, d) or (t0, x, d, x_ref, u_ref, u_prev) for the common case -- t0 the step's start
 * (time.perf_counter(), seconds), x a float64 vector of nx entries, d None, a float64 vector of nd entries
 * (held over the horizon) or an (N, nd) float64 array, x_ref None, (nx,) (held) or (N+1, nx), u_ref None,
 * (nu,) (held) or (N, nu), u_prev None or (nu,), all finite, C-contiguous, None meaning zero -- writes x, the
 * forecast and (with six arguments) the references into v, makes the native call and returns
 *   - when it accepted the step: the controller's Plan (the class given at construction), its attributes
 *     the template dict's with u, X, U (fresh copies of the plan buffers), the largest slack, the objective,
 *     the solver's iterations, iteration_status ["optimal"] and the times dict (linearize 0, assemble, solve,
 *     total = perf_counter() - t0) of this step: built here rather than by the dataclass's __init__, which
 *     is a Python function (frames and bytecode that a step starting with cold caches reloads);
 *   - when it accepted the step but the solve took longer than time_limit (an attribute, seconds; inf for
 *     none): (u, X, U, largest slack, objective, solver iterations, assemble seconds, solve seconds), for the
 *     controller's fallback;
 *   - the call's nonzero return code (1: the input needs the controller's check, 2: not solved by the default
 *     start, 3: the stage function failed).
 * Any other argument (a list, another dtype or shape, a non-finite entry) returns None before the
 * call, with the arguments before it possibly written into v (the Python step writes all of them again,
 * and the caller marks the references in v as not zero before a call with references): the Python step then
 * validates it (and raises the project's own error for a bad one) as for every other controller. The C code
 * never restates the problem: it only moves numbers. The riccati step has no rate terms, so no term of its
 * QP reads u_prev: it is checked and written like the others.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>
#include <math.h>
#include <string.h>
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>

typedef int (*native_step_fn)(const void *addresses, double tol);

typedef struct {
    PyObject_HEAD
    native_step_fn fn;
    const void *addresses; /* the native call's address table (NativeStep._addresses) */
    double tol;
    Py_ssize_t nx, nd, N, x_off, d_off, nu, xr_off, ur_off; /* (sizes; offsets of x, D, x_ref, u_ref in v;
                                                             * u_prev follows u_ref) */
    PyObject *owners;      /* tuple of the arrays below, kept alive */
    double *v;             /* step data [x, D, x_ref, u_ref, u_prev] */
    const double *stats;   /* [largest slack] */
    const double *info;    /* solver info: [0] iterations, [7] objective */
    const double *times;   /* [assemble, solve] seconds */
    PyObject *u, *X, *U;   /* plan buffers (C-contiguous float64 NumPy arrays), copied into the result */
    PyObject *plan_type;   /* the Plan class */
    PyObject *plan_template; /* dict: every attribute of an accepted plan, in the class's field order */
    double time_limit;     /* seconds (inf: none): a longer solve returns the parts for the fallback */
} StepCall;

static PyObject *perf_counter, *empty_tuple, *optimal;
/* the Plan attributes and times keys a step writes (the rest are the template's) */
static PyObject *k_u, *k_X, *k_U, *k_slack_max, *k_objective, *k_solver_iterations, *k_iteration_status, *k_times,
    *k_linearize, *k_assemble, *k_solve, *k_total;

static void StepCall_dealloc(StepCall *self) {
    Py_XDECREF(self->owners);
    Py_XDECREF(self->u);
    Py_XDECREF(self->X);
    Py_XDECREF(self->U);
    Py_XDECREF(self->plan_type);
    Py_XDECREF(self->plan_template);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* True when a buffer holds doubles in this machine's byte order (NumPy's float64: format "d"). */
static int is_f64(const Py_buffer *b) { return b->itemsize == 8 && b->format && strcmp(b->format, "d") == 0; }

/* True when a NumPy array is C-contiguous float64 in this machine's byte order. */
static int is_f64_array(PyArrayObject *a) {
    return PyArray_TYPE(a) == NPY_DOUBLE && PyArray_ISNBO(PyArray_DESCR(a)->byteorder) && PyArray_IS_C_CONTIGUOUS(a);
}

/* The data pointer of a writable C-contiguous float64 buffer of at least n entries, or NULL (error set). */
static double *buffer_of(PyObject *obj, Py_ssize_t n, const char *what) {
    Py_buffer b;
    if (PyObject_GetBuffer(obj, &b, PyBUF_WRITABLE | PyBUF_FORMAT | PyBUF_C_CONTIGUOUS) != 0) return NULL;
    double *p = (double *)b.buf;
    int ok = is_f64(&b) && b.len >= n * 8;
    PyBuffer_Release(&b); /* (the owners tuple keeps the array, and so its memory, alive) */
    if (!ok) {
        PyErr_Format(PyExc_ValueError, "StepCall: %s must be a C-contiguous float64 array of at least %zd entries",
                     what, n);
        return NULL;
    }
    return p;
}

static int StepCall_init(StepCall *self, PyObject *args, PyObject *kwds) {
    (void)kwds;
    unsigned long long fn, addresses;
    PyObject *v, *stats, *info, *times, *u, *X, *U, *plan_type, *plan_template;
    if (!PyArg_ParseTuple(args, "KKdnnnnnnnnOOOOOOOO!O!d", &fn, &addresses, &self->tol, &self->nx, &self->nd,
                          &self->N, &self->x_off, &self->d_off, &self->nu, &self->xr_off, &self->ur_off, &v, &stats,
                          &info, &times, &u, &X, &U, &PyType_Type, &plan_type, &PyDict_Type, &plan_template,
                          &self->time_limit))
        return -1;
    if (!fn || !addresses) {
        PyErr_SetString(PyExc_ValueError, "StepCall: null function or address table");
        return -1;
    }
    if (self->nx < 1 || self->nd < 0 || self->N < 1 || self->nu < 1 || self->x_off < 0
        || self->d_off < self->x_off + self->nx || self->xr_off < self->d_off + self->N * self->nd
        || self->ur_off < self->xr_off + (self->N + 1) * self->nx) {
        PyErr_SetString(PyExc_ValueError, "StepCall: inconsistent sizes");
        return -1;
    }
    self->fn = (native_step_fn)(uintptr_t)fn;
    self->addresses = (const void *)(uintptr_t)addresses;
    PyObject *plan_buffers[3] = {u, X, U};
    for (int j = 0; j < 3; j++) {
        PyObject *a = plan_buffers[j];
        if (!PyArray_CheckExact(a) || !is_f64_array((PyArrayObject *)a)) {
            PyErr_SetString(PyExc_ValueError, "StepCall: u, X and U must be C-contiguous float64 NumPy arrays");
            return -1;
        }
    }
    if (!(self->v = buffer_of(v, self->ur_off + (self->N + 1) * self->nu, "v"))
        || !(self->stats = buffer_of(stats, 1, "stats")) || !(self->info = buffer_of(info, 8, "info"))
        || !(self->times = buffer_of(times, 2, "times")))
        return -1;
    Py_XDECREF(self->owners);
    self->owners = PyTuple_Pack(4, v, stats, info, times);
    if (!self->owners) return -1;
    Py_INCREF(u); Py_XSETREF(self->u, u);
    Py_INCREF(X); Py_XSETREF(self->X, X);
    Py_INCREF(U); Py_XSETREF(self->U, U);
    Py_INCREF(plan_type); Py_XSETREF(self->plan_type, plan_type);
    Py_INCREF(plan_template); Py_XSETREF(self->plan_template, plan_template);
    return 0;
}

/* Set d[key] = value and drop the reference to value (NULL: an error already set). Returns 0 or -1. */
static int put(PyObject *d, PyObject *key, PyObject *value) {
    if (!value) return -1;
    int rc = PyDict_SetItem(d, key, value);
    Py_DECREF(value);
    return rc;
}

/* The accepted step's Plan: the template's attributes with this step's (the references to u, X, U are
 * taken over, also on error), its __dict__ set at once instead of running the dataclass's __init__. NULL on error. */
static PyObject *accepted_plan(StepCall *self, PyObject *u, PyObject *X, PyObject *U, double t0) {
    PyObject *plan = NULL, *times = NULL, *status = NULL;
    PyObject *d = PyDict_Copy(self->plan_template);
    int bad = !d || PyDict_SetItem(d, k_u, u) || PyDict_SetItem(d, k_X, X) || PyDict_SetItem(d, k_U, U);
    Py_DECREF(u);
    Py_DECREF(X);
    Py_DECREF(U);
    if (bad || put(d, k_slack_max, PyFloat_FromDouble(self->stats[0]))
        || put(d, k_objective, PyFloat_FromDouble(self->info[7]))
        || put(d, k_solver_iterations, PyLong_FromSsize_t((Py_ssize_t)self->info[0])))
        goto fail;
    if (!(status = PyList_New(1))) goto fail;
    Py_INCREF(optimal);
    PyList_SET_ITEM(status, 0, optimal);
    if (put(d, k_iteration_status, status)) goto fail;
    if (!(times = PyDict_New()) || put(times, k_linearize, PyFloat_FromDouble(0.0))
        || put(times, k_assemble, PyFloat_FromDouble(self->times[0]))
        || put(times, k_solve, PyFloat_FromDouble(self->times[1])))
        goto fail;
    if (!(plan = ((PyTypeObject *)self->plan_type)->tp_new((PyTypeObject *)self->plan_type, empty_tuple, NULL)))
        goto fail;
    PyObject *now = PyObject_CallNoArgs(perf_counter); /* (the same clock as the step's t0) */
    if (!now) goto fail;
    double total = PyFloat_AsDouble(now) - t0;
    Py_DECREF(now);
    if (put(times, k_total, PyFloat_FromDouble(total)) || PyDict_SetItem(d, k_times, times)
        || PyObject_GenericSetDict(plan, d, NULL))
        goto fail;
    Py_DECREF(times);
    Py_DECREF(d);
    return plan;
fail:
    Py_XDECREF(plan);
    Py_XDECREF(times);
    Py_XDECREF(d);
    return NULL;
}

/* Copy n finite doubles from src to dst; 1 when copied, 0 (nothing written) when one is not finite. */
static int take_finite(const double *src, Py_ssize_t n, double *dst) {
    for (Py_ssize_t i = 0; i < n; i++)
        if (!isfinite(src[i])) return 0;
    memcpy(dst, src, (size_t)n * sizeof(double));
    return 1;
}

/* Copy a finite float64 C-contiguous buffer of exactly the given shape (ndim 1: (n0,), ndim 2: (n0, n1))
 * into dst. Returns 1 when copied, 0 when the object is not of that form (nothing written). An aligned NumPy
 * array is read from its fields; anything else through the buffer protocol, which accepts the same arrays. */
static int take(PyObject *obj, int ndim, Py_ssize_t n0, Py_ssize_t n1, double *dst) {
    Py_ssize_t n = ndim == 1 ? n0 : n0 * n1;
    if (PyArray_CheckExact(obj) && PyArray_ISALIGNED((PyArrayObject *)obj)) {
        PyArrayObject *a = (PyArrayObject *)obj;
        const npy_intp *dims = PyArray_DIMS(a);
        if (!is_f64_array(a) || PyArray_NDIM(a) != ndim || dims[0] != n0 || (ndim == 2 && dims[1] != n1))
            return 0;
        return take_finite((const double *)PyArray_DATA(a), n, dst);
    }
    Py_buffer b;
    if (PyObject_CheckBuffer(obj) == 0) return 0;
    if (PyObject_GetBuffer(obj, &b, PyBUF_FORMAT | PyBUF_C_CONTIGUOUS) != 0) {
        PyErr_Clear(); /* (not contiguous, or no buffer: the Python step handles it) */
        return 0;
    }
    int ok = is_f64(&b) && b.ndim == ndim && b.shape && b.shape[0] == n0 && (ndim == 1 || b.shape[1] == n1)
             && take_finite((const double *)b.buf, n, dst);
    PyBuffer_Release(&b);
    return ok;
}

/* Copy rows x size values into dst from None (zeros), a (size,) buffer (held: every row the same) or a
 * (rows, size) buffer, as take() accepts them. Returns 1 when written, 0 when the object is of neither form. */
static int take_rows(PyObject *obj, Py_ssize_t rows, Py_ssize_t size, double *dst) {
    if (obj == Py_None) {
        memset(dst, 0, (size_t)(rows * size) * sizeof(double));
        return 1;
    }
    if (take(obj, 2, rows, size, dst) == 1) return 1;
    if (take(obj, 1, size, 0, dst) != 1) return 0;
    for (Py_ssize_t k = 1; k < rows; k++) memcpy(dst + k * size, dst, (size_t)size * sizeof(double));
    return 1;
}

/* A new C-contiguous float64 array of the shape of plan buffer a (checked at construction) holding a copy of
 * its values, as a.copy() makes it, and read-only: a Plan's arrays are the plan the controller shifts and falls
 * back on, so the caller may read them but not change them (as on the Python step). NULL on error (memory). */
static PyObject *copy_of(PyObject *a) {
    PyArrayObject *src = (PyArrayObject *)a;
    PyObject *out = PyArray_SimpleNew(PyArray_NDIM(src), PyArray_DIMS(src), NPY_DOUBLE);
    if (out) {
        memcpy(PyArray_DATA((PyArrayObject *)out), PyArray_DATA(src), (size_t)PyArray_NBYTES(src));
        PyArray_CLEARFLAGS((PyArrayObject *)out, NPY_ARRAY_WRITEABLE);
    }
    return out;
}

static PyObject *StepCall_call(StepCall *self, PyObject *args, PyObject *kwds) {
    PyObject *start, *x, *d = Py_None, *x_ref = NULL, *u_ref = NULL, *u_prev = NULL;
    if ((kwds && PyDict_GET_SIZE(kwds))
        || !PyArg_UnpackTuple(args, "StepCall", 2, 6, &start, &x, &d, &x_ref, &u_ref, &u_prev) || (x_ref && !u_prev)
        || !PyFloat_Check(start)) {
        PyErr_Clear();
        PyErr_SetString(PyExc_TypeError,
                        "StepCall takes (t0, x, d) or (t0, x, d, x_ref, u_ref, u_prev) positionally, t0 a float");
        return NULL;
    }
    const Py_ssize_t nx = self->nx, nd = self->nd, N = self->N;
    if (take(x, 1, nx, 0, self->v + self->x_off) != 1) Py_RETURN_NONE;
    /* (a forecast for a model without disturbances: the Python step checks its shape) */
    if (nd == 0 ? d != Py_None : take_rows(d, N, nd, self->v + self->d_off) != 1) Py_RETURN_NONE;
    /* (u_prev: checked and kept in v, though no term of a riccati QP reads it: the solver has no rate terms) */
    if (x_ref && (take_rows(x_ref, N + 1, nx, self->v + self->xr_off) != 1
                  || take_rows(u_ref, N, self->nu, self->v + self->ur_off) != 1
                  || (u_prev != Py_None && take(u_prev, 1, self->nu, 0, self->v + self->ur_off + N * self->nu) != 1)))
        Py_RETURN_NONE;
    /* (with the GIL held: released, another Python thread could take the interpreter and keep the step waiting
     * for it up to the switch interval, 5 ms, a hundred times the call) */
    int rc = self->fn(self->addresses, self->tol);
    if (rc != 0) return PyLong_FromLong(rc);
    PyObject *u = copy_of(self->u);
    PyObject *X = u ? copy_of(self->X) : NULL;
    PyObject *U = X ? copy_of(self->U) : NULL;
    if (!U) {
        Py_XDECREF(u);
        Py_XDECREF(X);
        return NULL;
    }
    if (!(self->times[1] <= self->time_limit)) /* (the controller's fallback: a solve over the time limit) */
        return Py_BuildValue("(NNNddndd)", u, X, U, self->stats[0], self->info[7], (Py_ssize_t)self->info[0],
                             self->times[0], self->times[1]);
    return accepted_plan(self, u, X, U, PyFloat_AS_DOUBLE(start));
}

static PyMemberDef StepCall_members[] = {
    {"time_limit", T_DOUBLE, offsetof(StepCall, time_limit), 0,
     "solve time (s) over which an accepted step is returned as its parts, for the controller's fallback (inf: "
     "none)"},
    {NULL, 0, 0, 0, NULL},
};

static PyTypeObject StepCallType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "ltvmpc._stepcall.StepCall",
    .tp_doc = PyDoc_STR("StepCall(fn, addresses, tol, nx, nd, N, x_off, d_off, nu, xr_off, ur_off, v, stats, info, "
                        "times, u, X, U, plan_type, plan_template, time_limit): one controller's native step as a "
                        "call (t0, x, d) or (t0, x, d, x_ref, u_ref, u_prev) -> a Plan, the plan's parts (over "
                        "the time limit), a return code, or None"),
    .tp_members = StepCall_members,
    .tp_basicsize = sizeof(StepCall),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)StepCall_init,
    .tp_dealloc = (destructor)StepCall_dealloc,
    .tp_call = (ternaryfunc)StepCall_call,
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_stepcall",
                                    "The native controller step's Python side as one call (ltvmpc.native_step).",
                                    -1, NULL, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__stepcall(void) {
    import_array(); /* (NumPy's C API; returns NULL with ImportError when NumPy cannot be imported) */
    if (PyType_Ready(&StepCallType) < 0) return NULL;
    optimal = PyUnicode_InternFromString("optimal");
    empty_tuple = PyTuple_New(0);
    if (!optimal || !empty_tuple) return NULL;
    PyObject **keys[] = {&k_u, &k_X, &k_U, &k_slack_max, &k_objective, &k_solver_iterations, &k_iteration_status,
                         &k_times, &k_linearize, &k_assemble, &k_solve, &k_total};
    const char *names[] = {"u", "X", "U", "slack_max", "objective", "solver_iterations", "iteration_status",
                           "times", "linearize", "assemble", "solve", "total"};
    for (size_t i = 0; i < sizeof keys / sizeof keys[0]; i++)
        if (!(*keys[i] = PyUnicode_InternFromString(names[i]))) return NULL;
    PyObject *time_module = PyImport_ImportModule("time");
    if (!time_module) return NULL;
    perf_counter = PyObject_GetAttrString(time_module, "perf_counter");
    Py_DECREF(time_module);
    if (!perf_counter) return NULL;
    PyObject *m = PyModule_Create(&module);
    if (!m) return NULL;
    Py_INCREF(&StepCallType);
    if (PyModule_AddObject(m, "StepCall", (PyObject *)&StepCallType) < 0) {
        Py_DECREF(&StepCallType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
