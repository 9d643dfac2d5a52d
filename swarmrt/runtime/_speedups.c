/*
 * Optional C speedups of the runtime's receive path (swarmrt.runtime.messages, .stigmergy).
 *
 * At scale a robot's step is dominated by the stigmergy PUTs it hears, most of them copies of
 * entries it already holds (Buzz floods every PUT on). These two functions do, per PUT, what
 * the Python code does, at C speed; each accepts and returns exactly what its Python
 * counterpart would (tests/test_speedups.py compares them on generated inputs). Without this
 * module the runtime takes the Python path, with the same results.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

/* The stigmergy PUT kind (messages.Kind.STIG_PUT) and the fields of a raw PUT: [kind, vid, key, value, timestamp, writer, origin_time]. */
#define KIND_STIG_PUT 2
#define PUT_ITEMS 7

/* Is `item` a raw message whose kind is a PUT: an array (a tuple) starting with the int 2? */
static int is_put_kind(PyObject *item)
{
    if (!PyTuple_CheckExact(item) || PyTuple_GET_SIZE(item) == 0)
        return 0;
    PyObject *kind = PyTuple_GET_ITEM(item, 0);
    if (!PyLong_CheckExact(kind))
        return 0;
    int overflow = 0;
    long value = PyLong_AsLongAndOverflow(kind, &overflow);
    return !overflow && value == KIND_STIG_PUT;
}

/* Are a raw PUT's fields what messages._entry_ok accepts (exact types, 0 <= timestamp < 2**63)? */
static int put_fields_ok(PyObject *put)
{
    if (PyTuple_GET_SIZE(put) != PUT_ITEMS)
        return 0;
    PyObject *vid = PyTuple_GET_ITEM(put, 1), *key = PyTuple_GET_ITEM(put, 2);
    PyObject *timestamp = PyTuple_GET_ITEM(put, 4), *writer = PyTuple_GET_ITEM(put, 5);
    PyObject *origin_time = PyTuple_GET_ITEM(put, 6);
    if (!PyLong_CheckExact(vid) || !(PyLong_CheckExact(key) || PyUnicode_CheckExact(key)) || !PyLong_CheckExact(timestamp)
        || !PyLong_CheckExact(writer) || !(PyFloat_CheckExact(origin_time) || PyLong_CheckExact(origin_time)))
        return 0;
    int overflow = 0;
    long long stamp = PyLong_AsLongLongAndOverflow(timestamp, &overflow);
    return !overflow && stamp >= 0; /* LLONG_MAX is messages.MAX_TIMESTAMP */
}

/* A new instance of the named tuple `type` holding put[first:first + count]. */
static PyObject *named_slice(PyTypeObject *type, PyObject *put, Py_ssize_t first, Py_ssize_t count)
{
    PyObject *made = type->tp_alloc(type, count);
    if (made == NULL)
        return NULL;
    for (Py_ssize_t i = 0; i < count; i++) {
        PyObject *field = PyTuple_GET_ITEM(put, first + i);
        Py_INCREF(field);
        PyTuple_SET_ITEM(made, i, field);
    }
    return made;
}

PyDoc_STRVAR(put_lane_doc,
"put_lane(raw_messages, put_type, entry_type) -> (start, stop, puts, vids, keys, timestamps, entries) | None\n\n"
"A packet's PUTs, when they are one block raw_messages[start:stop] of valid PUTs: each as a put_type\n"
"(StigPut) and as an entry_type (Entry), and their columns. None when there are no PUTs, several blocks,\n"
"or a PUT the radio does not allow (the message-by-message decoder then names it).");

static PyObject *put_lane(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 3 || !PyTuple_CheckExact(args[0]) || !PyType_Check(args[1]) || !PyType_Check(args[2])) {
        PyErr_SetString(PyExc_TypeError, "put_lane(raw_messages: tuple, put_type: type, entry_type: type)");
        return NULL;
    }
    PyObject *raw = args[0];
    PyTypeObject *put_type = (PyTypeObject *)args[1], *entry_type = (PyTypeObject *)args[2];
    if (!PyType_IsSubtype(put_type, &PyTuple_Type) || !PyType_IsSubtype(entry_type, &PyTuple_Type)) {
        PyErr_SetString(PyExc_TypeError, "put_lane: put_type and entry_type must be tuple types");
        return NULL;
    }
    Py_ssize_t size = PyTuple_GET_SIZE(raw), start = 0;
    while (start < size && !is_put_kind(PyTuple_GET_ITEM(raw, start)))
        start++;
    if (start == size)
        Py_RETURN_NONE;
    Py_ssize_t stop = start;
    while (stop < size && is_put_kind(PyTuple_GET_ITEM(raw, stop))) {
        if (!put_fields_ok(PyTuple_GET_ITEM(raw, stop)))
            Py_RETURN_NONE;
        stop++;
    }
    for (Py_ssize_t i = stop; i < size; i++)
        if (is_put_kind(PyTuple_GET_ITEM(raw, i)))
            Py_RETURN_NONE; /* a second block of PUTs: not what an out-queue sends */
    Py_ssize_t count = stop - start;
    PyObject *puts = PyTuple_New(count), *vids = PyTuple_New(count), *keys = PyTuple_New(count);
    PyObject *timestamps = PyTuple_New(count), *entries = PyTuple_New(count);
    if (puts == NULL || vids == NULL || keys == NULL || timestamps == NULL || entries == NULL)
        goto fail;
    for (Py_ssize_t i = 0; i < count; i++) {
        PyObject *put = PyTuple_GET_ITEM(raw, start + i);
        PyObject *message = named_slice(put_type, put, 1, PUT_ITEMS - 1);
        PyObject *entry = named_slice(entry_type, put, 3, 4);
        if (message == NULL || entry == NULL) {
            Py_XDECREF(message);
            Py_XDECREF(entry);
            goto fail;
        }
        PyTuple_SET_ITEM(puts, i, message);
        PyTuple_SET_ITEM(entries, i, entry);
        PyObject *vid = PyTuple_GET_ITEM(put, 1), *key = PyTuple_GET_ITEM(put, 2), *timestamp = PyTuple_GET_ITEM(put, 4);
        Py_INCREF(vid);
        Py_INCREF(key);
        Py_INCREF(timestamp);
        PyTuple_SET_ITEM(vids, i, vid);
        PyTuple_SET_ITEM(keys, i, key);
        PyTuple_SET_ITEM(timestamps, i, timestamp);
    }
    return Py_BuildValue("(nnNNNNN)", start, stop, puts, vids, keys, timestamps, entries);
fail:
    Py_XDECREF(puts);
    Py_XDECREF(vids);
    Py_XDECREF(keys);
    Py_XDECREF(timestamps);
    Py_XDECREF(entries);
    return NULL;
}

/* Would a PUT of `timestamp` carrying `entry` change `local`, the entry stored for its key: an older
 * timestamp there, or the same one from another writer? 1 or 0; -1 with an exception set. */
static int change_of(PyObject *local, PyObject *timestamp, PyObject *entry)
{
    int older = PyObject_RichCompareBool(PyTuple_GET_ITEM(local, 1), timestamp, Py_LT);
    if (older != 0)
        return older;
    int same = PyObject_RichCompareBool(PyTuple_GET_ITEM(local, 1), timestamp, Py_EQ);
    if (same <= 0)
        return same;
    return PyObject_RichCompareBool(PyTuple_GET_ITEM(local, 2), PyTuple_GET_ITEM(entry, 2), Py_NE);
}

PyDoc_STRVAR(next_change_doc,
"next_change(stored, keys, timestamps, entries, begin) -> int\n\n"
"The first i >= begin whose PUT (keys[i], timestamps[i], entries[i]) would change `stored` (a dict of\n"
"key -> Entry): the key is unknown, or its entry is not that very object and holds an older timestamp,\n"
"or the same timestamp from another writer. len(keys) if none would.");

static PyObject *next_change(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 5 || !PyDict_CheckExact(args[0]) || !PyTuple_CheckExact(args[1]) || !PyTuple_CheckExact(args[2])
        || !PyTuple_CheckExact(args[3]) || !PyLong_CheckExact(args[4])) {
        PyErr_SetString(PyExc_TypeError, "next_change(stored: dict, keys: tuple, timestamps: tuple, entries: tuple, begin: int)");
        return NULL;
    }
    PyObject *stored = args[0], *keys = args[1], *timestamps = args[2], *entries = args[3];
    Py_ssize_t count = PyTuple_GET_SIZE(keys), i = PyLong_AsSsize_t(args[4]);
    if (i == -1 && PyErr_Occurred())
        return NULL;
    if (i < 0) {
        PyErr_SetString(PyExc_ValueError, "next_change: begin must be >= 0");
        return NULL;
    }
    if (i > count)
        i = count;
    if (PyTuple_GET_SIZE(timestamps) != count || PyTuple_GET_SIZE(entries) != count) {
        PyErr_SetString(PyExc_ValueError, "next_change: keys, timestamps and entries differ in length");
        return NULL;
    }
    for (; i < count; i++) {
        PyObject *local = PyDict_GetItemWithError(stored, PyTuple_GET_ITEM(keys, i)); /* borrowed */
        if (local == NULL) {
            if (PyErr_Occurred())
                return NULL;
            break;
        }
        PyObject *entry = PyTuple_GET_ITEM(entries, i);
        if (local == entry)
            continue;
        if (!PyTuple_Check(local) || PyTuple_GET_SIZE(local) < 3 || !PyTuple_Check(entry) || PyTuple_GET_SIZE(entry) < 3) {
            PyErr_SetString(PyExc_TypeError, "next_change: entries are (value, timestamp, writer, origin_time) tuples");
            return NULL;
        }
        /* Held while compared: a comparison may run Python code, which could replace it in `stored`. */
        Py_INCREF(local);
        int changes = change_of(local, PyTuple_GET_ITEM(timestamps, i), entry);
        Py_DECREF(local);
        if (changes < 0)
            return NULL;
        if (changes)
            break;
    }
    return PyLong_FromSsize_t(i);
}

static PyMethodDef methods[] = {
    {"put_lane", (PyCFunction)(void (*)(void))put_lane, METH_FASTCALL, put_lane_doc},
    {"next_change", (PyCFunction)(void (*)(void))next_change, METH_FASTCALL, next_change_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef speedups = {
    .m_base = PyModuleDef_HEAD_INIT,
    .m_name = "swarmrt.runtime._speedups",
    .m_doc = "Optional C speedups of the runtime's receive path.",
    .m_size = -1,
    .m_methods = methods,
};

PyMODINIT_FUNC PyInit__speedups(void)
{
    return PyModule_Create(&speedups);
}
