/*
 * Optional C speedups of the runtime's receive path and out-queue (swarmrt.runtime.messages, .receive, .stigmergy, .outbox).
 *
 * At scale a robot's step is dominated by the stigmergy PUTs it hears, most of them copies of
 * entries it already holds (Buzz floods every PUT on), and the relays of the rest, packed again into full packets;
 * at small swarms, by the receive loop's own turns (accept_packets, handle_messages), the out-queue's (queue_message,
 * pack_packet) and a script's put (put_entry): the Python around their small steps cost more than the steps. These functions do, per PUT, what
 * the Python code does, at C speed; each accepts and returns exactly what its Python
 * counterpart would (tests/test_speedups.py compares them on generated inputs). Without this
 * module the runtime takes the Python path, with the same results.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stddef.h> /* offsetof */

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

/* A new `type` (a tuple, or a tuple type such as a named tuple) of `size` items, taking the reference of each;
 * NULL, with every item released, if an item is NULL (its error set) or it cannot be made. Cheaper than
 * Py_BuildValue, which parses its format, or than calling the type. */
static PyObject *instance_taking(PyTypeObject *type, Py_ssize_t size, PyObject **items)
{
    PyObject *tuple = type == &PyTuple_Type ? PyTuple_New(size) : type->tp_alloc(type, size);
    for (Py_ssize_t i = 0; tuple != NULL && i < size; i++)
        if (items[i] == NULL)
            Py_CLEAR(tuple);
    for (Py_ssize_t i = 0; i < size; i++) {
        if (tuple != NULL)
            PyTuple_SET_ITEM(tuple, i, items[i]);
        else
            Py_XDECREF(items[i]);
    }
    return tuple;
}

/* A new tuple of `size` items, taking the reference of each (instance_taking). */
static PyObject *tuple_taking(Py_ssize_t size, PyObject **items)
{
    return instance_taking(&PyTuple_Type, size, items);
}

PyDoc_STRVAR(put_lane_doc,
"put_lane(raw_messages, put_type, entry_type) -> (start, stop, puts, vids, keys, timestamps, entries) | None\n\n"
"A packet's PUTs, when they are one block raw_messages[start:stop] of valid PUTs: each as a put_type\n"
"(StigPut) and as an entry_type (Entry), and their columns. None when there are no PUTs, several blocks,\n"
"or a PUT the radio does not allow (the message-by-message decoder then names it). With both types None\n"
"the PUTs are not built (lazily, for a receiver that builds only those it stores): `puts` is the raw\n"
"block raw_messages[start:stop] and `entries` None.");

static PyObject *put_lane(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    int lazy = nargs == 3 && args[1] == Py_None && args[2] == Py_None;
    if (nargs != 3 || !PyTuple_CheckExact(args[0]) || (!lazy && (!PyType_Check(args[1]) || !PyType_Check(args[2])))) {
        PyErr_SetString(PyExc_TypeError, "put_lane(raw_messages: tuple, put_type: type | None, entry_type: type | None)");
        return NULL;
    }
    PyObject *raw = args[0];
    PyTypeObject *put_type = (PyTypeObject *)args[1], *entry_type = (PyTypeObject *)args[2];
    if (!lazy && (!PyType_IsSubtype(put_type, &PyTuple_Type) || !PyType_IsSubtype(entry_type, &PyTuple_Type))) {
        PyErr_SetString(PyExc_TypeError, "put_lane: put_type and entry_type must be tuple types, or both None");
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
    PyObject *puts = lazy ? PyTuple_GetSlice(raw, start, stop) : PyTuple_New(count), *vids = PyTuple_New(count);
    PyObject *keys = PyTuple_New(count), *timestamps = PyTuple_New(count), *entries = lazy ? Py_NewRef(Py_None) : PyTuple_New(count);
    if (puts == NULL || vids == NULL || keys == NULL || timestamps == NULL || entries == NULL)
        goto fail;
    for (Py_ssize_t i = 0; i < count; i++) {
        PyObject *put = PyTuple_GET_ITEM(raw, start + i);
        PyObject *vid = PyTuple_GET_ITEM(put, 1), *key = PyTuple_GET_ITEM(put, 2), *timestamp = PyTuple_GET_ITEM(put, 4);
        PyTuple_SET_ITEM(vids, i, Py_NewRef(vid));
        PyTuple_SET_ITEM(keys, i, Py_NewRef(key));
        PyTuple_SET_ITEM(timestamps, i, Py_NewRef(timestamp));
        if (lazy)
            continue;
        PyObject *message = named_slice(put_type, put, 1, PUT_ITEMS - 1);
        PyObject *entry = named_slice(entry_type, put, 3, 4);
        if (message == NULL || entry == NULL) {
            Py_XDECREF(message);
            Py_XDECREF(entry);
            goto fail;
        }
        PyTuple_SET_ITEM(puts, i, message);
        PyTuple_SET_ITEM(entries, i, entry);
    }
    return tuple_taking(7, (PyObject *[]){PyLong_FromSsize_t(start), PyLong_FromSsize_t(stop), puts, vids, keys, timestamps, entries});
fail:
    Py_XDECREF(puts);
    Py_XDECREF(vids);
    Py_XDECREF(keys);
    Py_XDECREF(timestamps);
    Py_XDECREF(entries);
    return NULL;
}

/* What a PUT of `timestamp` from `writer` does to `local`, the entry stored for its key: STORE it
 * (an older timestamp there), CONFLICT (the same timestamp from another writer) or NOTHING; -1 with an
 * exception set. */
enum { NOTHING = 0, STORE = 1, CONFLICT = 2 };

static int effect_on(PyObject *local, PyObject *timestamp, PyObject *writer)
{
    int older = PyObject_RichCompareBool(PyTuple_GET_ITEM(local, 1), timestamp, Py_LT);
    if (older != 0)
        return older < 0 ? -1 : STORE;
    int same = PyObject_RichCompareBool(PyTuple_GET_ITEM(local, 1), timestamp, Py_EQ);
    if (same <= 0)
        return same;
    int other = PyObject_RichCompareBool(PyTuple_GET_ITEM(local, 2), writer, Py_NE);
    return other <= 0 ? other : CONFLICT;
}

/* Is `types` a tuple of exactly `count` types, each a tuple type (the named tuples a function builds or checks)? */
static int tuple_types(PyObject *types, Py_ssize_t count)
{
    if (!PyTuple_CheckExact(types) || PyTuple_GET_SIZE(types) != count)
        return 0;
    for (Py_ssize_t t = 0; t < count; t++)
        if (!PyType_Check(PyTuple_GET_ITEM(types, t)) || !PyType_IsSubtype((PyTypeObject *)PyTuple_GET_ITEM(types, t), &PyTuple_Type))
            return 0;
    return 1;
}

/* Is `value` a tuple of at least `size` items? */
static int tuple_of(PyObject *value, Py_ssize_t size)
{
    return PyTuple_Check(value) && PyTuple_GET_SIZE(value) >= size;
}

PyDoc_STRVAR(store_newer_doc,
"store_newer(stored, keys, timestamps, entries, entry_type=None) -> (stop, present_change, stored_indices, stored_entries)\n\n"
"Store into `stored` (a dict of key -> Entry) each entries[i] whose PUT is newer than what\n"
"`stored` holds for keys[i] (unknown, or an older timestamp; the very entry already held is no change),\n"
"until the first PUT of the same timestamp from another writer (a conflict): `stop` is its index, else\n"
"len(keys). `present_change`: how the count of present (not removed) keys changed; `stored_indices`: the\n"
"i stored, in order; `stored_entries`: what was stored, by index (stored_entries[i] for each i stored).\n"
"That is `entries` itself, unless `entry_type` is given: then entries[i] is a raw PUT (kind, vid, key,\n"
"value, timestamp, writer, origin_time), what is stored for it a new entry_type of its last four fields\n"
"(put_lane's lazy lane: only the PUTs stored are built), and `stored_entries` a new tuple holding those\n"
"at their indices and None elsewhere.");

static PyObject *store_newer(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs < 4 || nargs > 5 || !PyDict_CheckExact(args[0]) || !PyTuple_CheckExact(args[1]) || !PyTuple_CheckExact(args[2])
        || !PyTuple_CheckExact(args[3]) || (nargs == 5 && args[4] != Py_None && !PyType_Check(args[4]))) {
        PyErr_SetString(PyExc_TypeError, "store_newer(stored: dict, keys: tuple, timestamps: tuple, entries: tuple, entry_type: type | None = None)");
        return NULL;
    }
    PyObject *stored = args[0], *keys = args[1], *timestamps = args[2], *entries = args[3];
    PyTypeObject *entry_type = nargs == 5 && args[4] != Py_None ? (PyTypeObject *)args[4] : NULL;
    if (entry_type != NULL && !PyType_IsSubtype(entry_type, &PyTuple_Type)) {
        PyErr_SetString(PyExc_TypeError, "store_newer: entry_type must be a tuple type");
        return NULL;
    }
    Py_ssize_t count = PyTuple_GET_SIZE(keys), i = 0, present = 0;
    if (PyTuple_GET_SIZE(timestamps) != count || PyTuple_GET_SIZE(entries) != count) {
        PyErr_SetString(PyExc_ValueError, "store_newer: keys, timestamps and entries differ in length");
        return NULL;
    }
    PyObject *indices = PyList_New(0), *made = entry_type != NULL ? PyTuple_New(count) : Py_NewRef(entries);
    if (indices == NULL || made == NULL)
        goto fail;
    if (entry_type != NULL)
        for (Py_ssize_t j = 0; j < count; j++)
            PyTuple_SET_ITEM(made, j, Py_NewRef(Py_None));
    for (; i < count; i++) {
        PyObject *key = PyTuple_GET_ITEM(keys, i), *given = PyTuple_GET_ITEM(entries, i);
        if (entry_type != NULL ? !tuple_of(given, PUT_ITEMS) : !tuple_of(given, 3)) {
            PyErr_SetString(PyExc_TypeError, entry_type != NULL ? "store_newer: entries are raw PUTs of 7 fields"
                                                                : "store_newer: entries are (value, timestamp, writer, origin_time) tuples");
            goto fail;
        }
        PyObject *writer = PyTuple_GET_ITEM(given, entry_type != NULL ? 5 : 2);
        PyObject *local = PyDict_GetItemWithError(stored, key); /* borrowed */
        int effect;
        if (local == NULL) {
            if (PyErr_Occurred())
                goto fail;
            effect = STORE;
        } else if (local == given) {
            continue;
        } else {
            if (!tuple_of(local, 3)) {
                PyErr_SetString(PyExc_TypeError, "store_newer: entries are (value, timestamp, writer, origin_time) tuples");
                goto fail;
            }
            /* Held while compared: a comparison may run Python code, which could replace it in `stored`. */
            Py_INCREF(local);
            effect = effect_on(local, PyTuple_GET_ITEM(timestamps, i), writer);
            if (effect == STORE)
                present -= PyTuple_GET_ITEM(local, 0) != Py_None;
            Py_DECREF(local);
        }
        if (effect < 0)
            goto fail;
        if (effect == CONFLICT)
            break;
        if (effect == STORE) {
            PyObject *entry = entry_type != NULL ? named_slice(entry_type, given, 3, 4) : Py_NewRef(given);
            PyObject *index = entry == NULL ? NULL : PyLong_FromSsize_t(i);
            int ok = index != NULL && PyDict_SetItem(stored, key, entry) == 0 && PyList_Append(indices, index) == 0;
            Py_XDECREF(index);
            if (!ok) {
                Py_XDECREF(entry);
                goto fail;
            }
            if (entry_type != NULL) {
                Py_DECREF(PyTuple_GET_ITEM(made, i));
                PyTuple_SET_ITEM(made, i, entry); /* the tuple takes this reference */
            } else {
                Py_DECREF(entry);
            }
            present += PyTuple_GET_ITEM(given, entry_type != NULL ? 3 : 0) != Py_None;
        }
    }
    return tuple_taking(4, (PyObject *[]){PyLong_FromSsize_t(i), PyLong_FromSsize_t(present), indices, made});
fail:
    Py_XDECREF(indices);
    Py_XDECREF(made);
    return NULL;
}

/* Drop `key` from lanes[lane_number] if it is there (a dict's pop(key, None)); -1 with an exception set. */
static int discard(PyObject *lanes, PyObject *lane_number, PyObject *key)
{
    Py_ssize_t was = PyLong_AsSsize_t(lane_number);
    if (was == -1 && PyErr_Occurred())
        return -1;
    if (was < 0 || was >= PyList_GET_SIZE(lanes) || !PyDict_CheckExact(PyList_GET_ITEM(lanes, was))) {
        PyErr_SetString(PyExc_ValueError, "the out-queue's lane_of names no lane");
        return -1;
    }
    PyObject *lane = PyList_GET_ITEM(lanes, was);
    int present = PyDict_Contains(lane, key);
    return present <= 0 ? present : PyDict_DelItem(lane, key);
}

/* pack((kind, *message)): a message's wire bytes, its kind (lane number) first; NULL with an exception set. */
static PyObject *pack_with_kind(PyObject *pack, PyObject *kind, PyObject *message)
{
    Py_ssize_t size = PyTuple_GET_SIZE(message);
    PyObject *kind_first = PyTuple_New(size + 1);
    if (kind_first == NULL)
        return NULL;
    PyTuple_SET_ITEM(kind_first, 0, Py_NewRef(kind));
    for (Py_ssize_t f = 0; f < size; f++)
        PyTuple_SET_ITEM(kind_first, f + 1, Py_NewRef(PyTuple_GET_ITEM(message, f)));
    PyObject *bytes = PyObject_CallOneArg(pack, kind_first);
    Py_DECREF(kind_first);
    return bytes;
}

/* outbox.enqueue: queue `item` in `lane` (lanes[lane_number]) under `replaces`, first dropping what waits under
 * that key in the lane it was last queued in (lane_of[replaces]) if another; 0, or -1 with an exception set. */
static int enqueue(PyObject *lanes, PyObject *lane_of, PyObject *lane, PyObject *lane_number, PyObject *replaces, PyObject *item)
{
    PyObject *previous = PyDict_GetItemWithError(lane_of, replaces); /* borrowed */
    Py_XINCREF(previous);
    int ok = previous != NULL || !PyErr_Occurred();
    int moved = ok && (previous == NULL ? 1 : PyObject_RichCompareBool(previous, lane_number, Py_NE));
    if (moved < 0)
        ok = moved = 0;
    if (ok && moved && previous != NULL)
        ok = discard(lanes, previous, replaces) == 0;
    Py_XDECREF(previous);
    if (ok && moved)
        ok = PyDict_SetItem(lane_of, replaces, lane_number) == 0;
    if (ok)
        ok = PyDict_SetItem(lane, replaces, item) == 0;
    return ok ? 0 : -1;
}

PyDoc_STRVAR(queue_relays_doc,
"queue_relays(lanes, lane_of, lane, max_bytes, pack, vid, keys, indices, start, messages, encoded, entries, put_type=None) -> dropped\n\n"
"Outbox.push(messages[start + i], (vid, keys[i]), encoded[start + i], entries[i]) into lane number `lane` of\n"
"`lanes` (an Outbox's lanes and lane_of), for each i of `indices` in order; a message without its bytes\n"
"(None) is encoded as pack((lane, *message)). Messages over `max_bytes` are not queued: `dropped` counts them.\n"
"With `put_type`, messages[start:] are raw PUTs (put_lane's lazy lane): each is queued as put_type(raw[1:]),\n"
"encoded as pack(raw).");

static PyObject *queue_relays(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs < 12 || nargs > 13 || !PyList_CheckExact(args[0]) || !PyDict_CheckExact(args[1]) || !PyLong_CheckExact(args[2])
        || !PyLong_CheckExact(args[3]) || !PyCallable_Check(args[4]) || !PyTuple_CheckExact(args[6]) || !PyList_CheckExact(args[7])
        || !PyLong_CheckExact(args[8]) || !PyTuple_CheckExact(args[9]) || !PySequence_Check(args[10]) || !PyTuple_CheckExact(args[11])
        || (nargs == 13 && args[12] != Py_None && !PyType_Check(args[12]))) {
        PyErr_SetString(PyExc_TypeError, "queue_relays(lanes: list, lane_of: dict, lane: int, max_bytes: int, pack, vid, keys: tuple, "
                                         "indices: list, start: int, messages: tuple, encoded: sequence, entries: tuple, put_type: type | None = None)");
        return NULL;
    }
    PyObject *lanes = args[0], *lane_of = args[1], *lane_number = args[2], *pack = args[4], *vid = args[5];
    PyObject *keys = args[6], *indices = args[7], *messages = args[9], *encoded = args[10], *entries = args[11];
    Py_ssize_t lane_index = PyLong_AsSsize_t(lane_number), max_bytes = PyLong_AsSsize_t(args[3]), start = PyLong_AsSsize_t(args[8]);
    if (PyErr_Occurred())
        return NULL;
    if (lane_index < 0 || lane_index >= PyList_GET_SIZE(lanes) || !PyDict_CheckExact(PyList_GET_ITEM(lanes, lane_index)) || start < 0) {
        PyErr_SetString(PyExc_ValueError, "queue_relays: no such lane, or a negative start");
        return NULL;
    }
    PyTypeObject *put_type = nargs == 13 && args[12] != Py_None ? (PyTypeObject *)args[12] : NULL;
    if (put_type != NULL && !PyType_IsSubtype(put_type, &PyTuple_Type)) {
        PyErr_SetString(PyExc_TypeError, "queue_relays: put_type must be a tuple type");
        return NULL;
    }
    /* `encoded`: a tuple, or a decoded packet's MessageBytes (any sequence) */
    Py_ssize_t encoded_size = PyTuple_CheckExact(encoded) ? PyTuple_GET_SIZE(encoded) : PySequence_Size(encoded);
    if (encoded_size < 0)
        return NULL;
    PyObject *lane = PyList_GET_ITEM(lanes, lane_index);
    Py_ssize_t dropped = 0;
    for (Py_ssize_t n = 0; n < PyList_GET_SIZE(indices); n++) {
        Py_ssize_t i = PyLong_AsSsize_t(PyList_GET_ITEM(indices, n));
        if (i == -1 && PyErr_Occurred())
            return NULL;
        if (i < 0 || i >= PyTuple_GET_SIZE(keys) || i >= PyTuple_GET_SIZE(entries) || start + i >= PyTuple_GET_SIZE(messages)
            || start + i >= encoded_size) {
            PyErr_SetString(PyExc_IndexError, "queue_relays: an index past the run");
            return NULL;
        }
        PyObject *given = PyTuple_GET_ITEM(messages, start + i), *message;
        PyObject *bytes = PyTuple_CheckExact(encoded) ? Py_NewRef(PyTuple_GET_ITEM(encoded, start + i)) : PySequence_GetItem(encoded, start + i);
        if (bytes == NULL)
            return NULL;
        if (bytes == Py_None) /* no bytes came with it: encoded below */
            Py_CLEAR(bytes);
        if (put_type != NULL && !tuple_of(given, PUT_ITEMS)) {
            Py_XDECREF(bytes);
            PyErr_SetString(PyExc_TypeError, "queue_relays: raw PUTs have 7 fields");
            return NULL;
        }
        if (put_type == NULL && bytes == NULL && !PyTuple_Check(given)) {
            PyErr_SetString(PyExc_TypeError, "queue_relays: messages are tuples");
            return NULL;
        }
        message = put_type != NULL ? named_slice(put_type, given, 1, PUT_ITEMS - 1) : Py_NewRef(given);
        if (message == NULL) {
            Py_XDECREF(bytes);
            return NULL;
        }
        if (bytes == NULL && put_type != NULL) {
            bytes = PyObject_CallOneArg(pack, given); /* a raw PUT starts with its kind, the PUT lane's number */
        } else if (bytes == NULL) {
            bytes = pack_with_kind(pack, lane_number, message);
        }
        if (bytes == NULL) {
            Py_DECREF(message);
            return NULL;
        }
        Py_ssize_t length = PyObject_Length(bytes);
        if (length < 0 || length > max_bytes) {
            Py_DECREF(bytes);
            Py_DECREF(message);
            if (length < 0)
                return NULL;
            dropped++;
            continue;
        }
        PyObject *replaces = PyTuple_Pack(2, vid, PyTuple_GET_ITEM(keys, i));
        PyObject *queued = replaces == NULL ? NULL : PyTuple_Pack(3, bytes, message, PyTuple_GET_ITEM(entries, i));
        Py_DECREF(bytes);
        Py_DECREF(message);
        if (queued == NULL) {
            Py_XDECREF(replaces);
            return NULL;
        }
        int ok = enqueue(lanes, lane_of, lane, lane_number, replaces, queued) == 0;
        Py_DECREF(replaces);
        Py_DECREF(queued);
        if (!ok)
            return NULL;
    }
    return PyLong_FromSsize_t(dropped);
}

/* -- The send side: Outbox.push and Outbox.pack ------------------------------------------ */

PyDoc_STRVAR(queue_message_doc,
"queue_message(lanes, lane_of, kinds, serial, max_bytes, pack, message, replaces, encoded, entry) -> size\n\n"
"outbox.queue_message_in_python: Outbox.push on an outbox's lanes, lane_of and serial (an iterator of keys),\n"
"`kinds` its lane number by message type; returns the message's size, and queues nothing if over `max_bytes`.");

static PyObject *queue_message(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 10 || !PyList_CheckExact(args[0]) || !PyDict_CheckExact(args[1]) || !PyDict_CheckExact(args[2])
        || !PyIter_Check(args[3]) || !PyLong_CheckExact(args[4])) {
        PyErr_SetString(PyExc_TypeError, "queue_message(lanes: list, lane_of: dict, kinds: dict, serial: iterator, max_bytes: int, pack, "
                                         "message, replaces, encoded: bytes | None, entry)");
        return NULL;
    }
    PyObject *lanes = args[0], *lane_of = args[1], *serial = args[3], *pack = args[5], *message = args[6], *replaces = args[7];
    Py_ssize_t max_bytes = PyLong_AsSsize_t(args[4]);
    if (max_bytes == -1 && PyErr_Occurred())
        return NULL;
    PyObject *lane_number = PyDict_GetItemWithError(args[2], (PyObject *)Py_TYPE(message)); /* borrowed */
    if (lane_number == NULL) {
        if (!PyErr_Occurred())
            PyErr_SetObject(PyExc_KeyError, (PyObject *)Py_TYPE(message));
        return NULL;
    }
    Py_ssize_t lane_index = PyLong_AsSsize_t(lane_number);
    if (lane_index == -1 && PyErr_Occurred())
        return NULL;
    if (lane_index < 0 || lane_index >= PyList_GET_SIZE(lanes) || !PyDict_CheckExact(PyList_GET_ITEM(lanes, lane_index))) {
        PyErr_SetString(PyExc_ValueError, "queue_message: kinds names no lane");
        return NULL;
    }
    PyObject *lane = PyList_GET_ITEM(lanes, lane_index), *encoded;
    if (args[8] != Py_None) {
        encoded = Py_NewRef(args[8]);
    } else if (PyTuple_Check(message)) {
        encoded = pack_with_kind(pack, lane_number, message);
    } else {
        PyErr_SetString(PyExc_TypeError, "queue_message: messages are tuples");
        return NULL;
    }
    Py_ssize_t size = encoded == NULL ? -1 : PyObject_Length(encoded);
    if (size < 0 || size > max_bytes) {
        Py_XDECREF(encoded);
        return size < 0 ? NULL : PyLong_FromSsize_t(size);
    }
    PyObject *item = tuple_taking(3, (PyObject *[]){encoded, Py_NewRef(message), Py_NewRef(args[9])});
    int ok = item != NULL;
    if (ok && replaces == Py_None) {
        PyObject *key = PyIter_Next(serial);
        if (key == NULL && !PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "queue_message: the serial keys ran out");
        ok = key != NULL && PyDict_SetItem(lane, key, item) == 0;
        Py_XDECREF(key);
    } else if (ok) {
        ok = enqueue(lanes, lane_of, lane, lane_number, replaces, item) == 0;
    }
    Py_XDECREF(item);
    return ok ? PyLong_FromSsize_t(size) : NULL;
}

/* The version every packet starts with (messages.VERSION): a packet is [VERSION, sender, seq, send_time, [message, ...]]. */
#define WIRE_VERSION 1
/* The most bytes a packet's header takes before its messages: array header, version, two int64, a float64, array32 header. */
#define HEADER_MAX (1 + 1 + 9 + 9 + 9 + 5)

/* The stigmergy's freeze(value) (messages.freeze): `value` itself where it is a scalar that survives the round trip
 * (None, a bool, a float, an int msgpack carries), as freeze returns them, else freeze's result; NULL with an exception set. */
static PyObject *frozen(PyObject *freeze, PyObject *value)
{
    if (value == Py_None || PyBool_Check(value) || PyFloat_CheckExact(value))
        return Py_NewRef(value);
    if (PyLong_CheckExact(value)) {
        int overflow = 0;
        (void)PyLong_AsLongLongAndOverflow(value, &overflow); /* cannot fail on an int */
        if (!overflow)
            return Py_NewRef(value);
    }
    return PyObject_CallOneArg(freeze, value);
}

/* A put's timestamp after `stored` (its entry's timestamp): min(stored + 1, MAX_TIMESTAMP), MAX_TIMESTAMP being
 * LLONG_MAX; NULL with an exception set. */
static PyObject *next_timestamp(PyObject *stored)
{
    int overflow = 0;
    long long stamp = PyLong_CheckExact(stored) ? PyLong_AsLongLongAndOverflow(stored, &overflow) : -1;
    if (PyLong_CheckExact(stored) && !overflow && stamp >= 0)
        return PyLong_FromLongLong(stamp == LLONG_MAX ? LLONG_MAX : stamp + 1);
    /* Not a timestamp a robot stores: Python's arithmetic, as min(stored + 1, MAX_TIMESTAMP) would do it. */
    PyObject *one = PyLong_FromLong(1), *cap = PyLong_FromLongLong(LLONG_MAX);
    PyObject *next = one == NULL || cap == NULL ? NULL : PyNumber_Add(stored, one);
    int capped = next == NULL ? -1 : PyObject_RichCompareBool(cap, next, Py_LT);
    Py_XDECREF(one);
    if (capped != 0)
        Py_CLEAR(next);
    if (capped == 1)
        next = Py_NewRef(cap);
    Py_XDECREF(cap);
    return next;
}

PyDoc_STRVAR(put_entry_doc,
"put_entry(lanes, lane_of, max_bytes, pack, refuse, types, freeze, check_key, entries, vid, key, value, writer, time) -> int\n\n"
"stigmergy.put_entry_in_python: VirtualStigmergy.put of stigmergy `vid` (its `entries`) by robot `writer` at `time`,\n"
"its PUT queued on an out-queue's lanes; returns the change in the count of present keys. `refuse(message, size)`\n"
"raises an oversize PUT's error, `check_key(key)` a bad key's; `types` is (Entry, StigPut).");

static PyObject *put_entry(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 14 || !PyList_CheckExact(args[0]) || PyList_GET_SIZE(args[0]) <= KIND_STIG_PUT
        || !PyDict_CheckExact(PyList_GET_ITEM(args[0], KIND_STIG_PUT)) || !PyDict_CheckExact(args[1]) || !PyLong_CheckExact(args[2])
        || !PyTuple_CheckExact(args[5]) || PyTuple_GET_SIZE(args[5]) != 2 || !PyType_Check(PyTuple_GET_ITEM(args[5], 0))
        || !PyType_Check(PyTuple_GET_ITEM(args[5], 1)) || !PyDict_CheckExact(args[8])) {
        PyErr_SetString(PyExc_TypeError, "put_entry(lanes: list (a dict at the PUT lane), lane_of: dict, max_bytes: int, pack, refuse, "
                                         "types: (type, type), freeze, check_key, entries: dict, vid, key, value, writer, time)");
        return NULL;
    }
    PyObject *lanes = args[0], *pack = args[3], *refuse = args[4], *freeze = args[6], *check_key = args[7], *entries = args[8];
    PyObject *vid = args[9], *key = args[10], *value = args[11], *writer = args[12], *time = args[13];
    PyTypeObject *entry_type = (PyTypeObject *)PyTuple_GET_ITEM(args[5], 0), *put_type = (PyTypeObject *)PyTuple_GET_ITEM(args[5], 1);
    Py_ssize_t max_bytes = PyLong_AsSsize_t(args[2]);
    if (max_bytes == -1 && PyErr_Occurred())
        return NULL;
    if (!PyLong_CheckExact(key) && !PyUnicode_CheckExact(key)) { /* the stigmergy's check raises its own error */
        PyObject *checked = PyObject_CallOneArg(check_key, key);
        if (checked == NULL)
            return NULL;
        Py_DECREF(checked);
    }
    /* A reference of its own: freeze and pack may run Python code. */
    PyObject *current = Py_XNewRef(PyDict_GetItemWithError(entries, key));
    if (current == NULL && PyErr_Occurred())
        return NULL;
    if (current != NULL && (!PyTuple_Check(current) || PyTuple_GET_SIZE(current) < 2)) {
        PyErr_SetString(PyExc_TypeError, "put_entry: a stored entry is a tuple (value, timestamp, ...)");
        Py_DECREF(current);
        return NULL;
    }
    int was_present = current != NULL && PyTuple_GET_ITEM(current, 0) != Py_None;
    if (value == Py_None && !was_present) {
        Py_XDECREF(current);
        return PyLong_FromLong(0);
    }
    PyObject *timestamp = current == NULL ? PyLong_FromLong(1) : next_timestamp(PyTuple_GET_ITEM(current, 1));
    Py_XDECREF(current);
    PyObject *frozen_value = timestamp == NULL ? NULL : frozen(freeze, value);
    if (frozen_value == NULL) {
        Py_XDECREF(timestamp);
        return NULL;
    }
    int is_present = frozen_value != Py_None;
    PyObject *entry = instance_taking(entry_type, 4, (PyObject *[]){Py_NewRef(frozen_value), Py_NewRef(timestamp), Py_NewRef(writer),
                                                                    Py_NewRef(time)});
    PyObject *message = instance_taking(put_type, 6, (PyObject *[]){Py_NewRef(vid), Py_NewRef(key), frozen_value, timestamp,
                                                                    Py_NewRef(writer), Py_NewRef(time)});
    PyObject *lane_number = PyLong_FromLong(KIND_STIG_PUT);
    PyObject *encoded = entry == NULL || message == NULL || lane_number == NULL ? NULL : pack_with_kind(pack, lane_number, message);
    Py_ssize_t size = encoded == NULL ? -1 : PyObject_Length(encoded);
    int ok = size >= 0;
    if (ok && size > max_bytes) {
        PyObject *refused = PyObject_CallFunction(refuse, "On", message, size);
        if (refused != NULL) {
            Py_DECREF(refused);
            PyErr_SetString(PyExc_SystemError, "put_entry: refuse returned instead of raising");
        }
        ok = 0;
    }
    PyObject *replaces = ok ? PyTuple_Pack(2, vid, key) : NULL;
    PyObject *item = replaces == NULL ? NULL : tuple_taking(3, (PyObject *[]){Py_NewRef(encoded), Py_NewRef(message), Py_NewRef(entry)});
    ok = item != NULL && enqueue(lanes, args[1], PyList_GET_ITEM(lanes, KIND_STIG_PUT), lane_number, replaces, item) == 0
         && PyDict_SetItem(entries, key, entry) == 0;
    Py_XDECREF(item);
    Py_XDECREF(replaces);
    Py_XDECREF(encoded);
    Py_XDECREF(lane_number);
    Py_XDECREF(message);
    Py_XDECREF(entry);
    return ok ? PyLong_FromLong(is_present - was_present) : NULL;
}

PyDoc_STRVAR(push_broadcast_doc,
"push_broadcast(lanes, lane_of, kinds, serial, max_bytes, pack, refuse, freeze, broadcast_type, topic, value) -> size\n\n"
"outbox.push_broadcast_in_python: Neighbors.broadcast's Outbox.push of broadcast_type(topic, freeze(value)), queued\n"
"by queue_message; `refuse(message, size)` raises an oversize one's error. Returns the size.");

static PyObject *push_broadcast(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 11 || !PyLong_CheckExact(args[4]) || !PyType_Check(args[8])) {
        PyErr_SetString(PyExc_TypeError, "push_broadcast(lanes, lane_of, kinds, serial, max_bytes: int, pack, refuse, freeze, "
                                         "broadcast_type: type, topic, value)");
        return NULL;
    }
    Py_ssize_t max_bytes = PyLong_AsSsize_t(args[4]);
    if (max_bytes == -1 && PyErr_Occurred())
        return NULL;
    PyObject *value = frozen(args[7], args[10]);
    PyObject *message = value == NULL ? NULL : instance_taking((PyTypeObject *)args[8], 2, (PyObject *[]){Py_NewRef(args[9]), value});
    if (message == NULL)
        return NULL;
    PyObject *queue_args[10] = {args[0], args[1], args[2], args[3], args[4], args[5], message, Py_None, Py_None, Py_None};
    PyObject *size = queue_message(module, queue_args, 10);
    Py_ssize_t bytes = size == NULL ? -1 : PyLong_AsSsize_t(size);
    if (bytes > max_bytes) {
        Py_CLEAR(size);
        PyObject *refused = PyObject_CallFunction(args[6], "On", message, bytes);
        if (refused != NULL) {
            Py_DECREF(refused);
            PyErr_SetString(PyExc_SystemError, "push_broadcast: refuse returned instead of raising");
        }
    }
    Py_DECREF(message);
    return size;
}

/* Write the `width` low bytes of `value` at `out`, big-endian (msgpack's order). */
static void put_big_endian(unsigned char *out, unsigned long long value, int width)
{
    for (int i = width - 1; i >= 0; i--, value >>= 8)
        out[i] = (unsigned char)value;
}

/* Write a msgpack type byte and a `width`-byte big-endian value at `out`; returns the bytes written. */
static Py_ssize_t put_typed(unsigned char *out, unsigned char type, unsigned long long value, int width)
{
    out[0] = type;
    put_big_endian(out + 1, value, width);
    return 1 + width;
}

/* Write the int `value` at `out` in the form msgpack's packer gives it (the shortest of fixint, [u]int8..64);
 * returns the bytes written, or -1 with OverflowError set where msgpack cannot carry it. */
static Py_ssize_t put_int(unsigned char *out, PyObject *value)
{
    int overflow = 0;
    long long number = PyLong_AsLongLongAndOverflow(value, &overflow);
    if (overflow == 0 && number == -1 && PyErr_Occurred())
        return -1;
    if (overflow == 0 && number < 0) {
        if (number >= -32) {
            out[0] = (unsigned char)number; /* negative fixint: 0xe0..0xff */
            return 1;
        }
        if (number >= INT8_MIN)
            return put_typed(out, 0xd0, (unsigned long long)number, 1);
        if (number >= INT16_MIN)
            return put_typed(out, 0xd1, (unsigned long long)number, 2);
        if (number >= INT32_MIN)
            return put_typed(out, 0xd2, (unsigned long long)number, 4);
        return put_typed(out, 0xd3, (unsigned long long)number, 8);
    }
    if (overflow < 0) {
        PyErr_SetString(PyExc_OverflowError, "pack_packet: an int below -2**63");
        return -1;
    }
    unsigned long long positive = overflow == 0 ? (unsigned long long)number : PyLong_AsUnsignedLongLong(value);
    if (positive == (unsigned long long)-1 && PyErr_Occurred())
        return -1;
    if (positive < 0x80) {
        out[0] = (unsigned char)positive; /* positive fixint */
        return 1;
    }
    if (positive <= UINT8_MAX)
        return put_typed(out, 0xcc, positive, 1);
    if (positive <= UINT16_MAX)
        return put_typed(out, 0xcd, positive, 2);
    if (positive <= UINT32_MAX)
        return put_typed(out, 0xce, positive, 4);
    return put_typed(out, 0xcf, positive, 8);
}

/* Write a msgpack array header of `count` items at `out` (fixarray, array16 or array32); returns the bytes written. */
static Py_ssize_t put_array_header(unsigned char *out, Py_ssize_t count)
{
    if (count < 16) {
        out[0] = (unsigned char)(0x90 | count);
        return 1;
    }
    return count <= UINT16_MAX ? put_typed(out, 0xdc, (unsigned long long)count, 2) : put_typed(out, 0xdd, (unsigned long long)count, 4);
}

/* Move into `taken` the first items of `lane` (an Outbox lane: a dict of key -> (bytes, message, entry)), in
 * order, while their bytes fit in *room, which goes down by theirs; 0, or -1 with an exception set. */
static int take_fitting(PyObject *lane, Py_ssize_t *room, PyObject *taken)
{
    PyObject *keys = PyList_New(0);
    if (keys == NULL)
        return -1;
    PyObject *key, *item;
    Py_ssize_t position = 0;
    while (PyDict_Next(lane, &position, &key, &item)) { /* borrowed; the lane is not changed while walked */
        if (!PyTuple_Check(item) || PyTuple_GET_SIZE(item) != 3 || !PyBytes_Check(PyTuple_GET_ITEM(item, 0))) {
            PyErr_SetString(PyExc_TypeError, "pack_packet: lane items are (bytes, message, entry)");
            goto fail;
        }
        Py_ssize_t size = PyBytes_GET_SIZE(PyTuple_GET_ITEM(item, 0));
        if (size > *room)
            break;
        *room -= size;
        if (PyList_Append(keys, key) < 0 || PyList_Append(taken, item) < 0)
            goto fail;
    }
    if (PyList_GET_SIZE(keys) == PyDict_GET_SIZE(lane))
        PyDict_Clear(lane);
    else
        for (Py_ssize_t i = 0; i < PyList_GET_SIZE(keys); i++)
            if (PyDict_DelItem(lane, PyList_GET_ITEM(keys, i)) < 0)
                goto fail;
    Py_DECREF(keys);
    return 0;
fail:
    Py_DECREF(keys);
    return -1;
}

/* The PUTs taken[first:] (Outbox items of StigPuts, at `first` of the packet's messages) as runs of one stigmergy
 * each, a tuple of run_type (PutRun) as messages.put_runs makes them; None if an entry is None (not known). */
static PyObject *put_runs_of(PyObject *taken, Py_ssize_t first, PyTypeObject *run_type)
{
    Py_ssize_t count = PyList_GET_SIZE(taken) - first;
    if (count == 0) { /* messages.put_runs has no first stigmergy to read */
        PyErr_SetString(PyExc_IndexError, "pack_packet: no PUTs to make runs of (run_min 0)");
        return NULL;
    }
    for (Py_ssize_t i = 0; i < count; i++) {
        PyObject *item = PyList_GET_ITEM(taken, first + i);
        if (!PyTuple_Check(PyTuple_GET_ITEM(item, 1)) || PyTuple_GET_SIZE(PyTuple_GET_ITEM(item, 1)) < 4) {
            PyErr_SetString(PyExc_TypeError, "pack_packet: the PUT lane's messages are StigPuts");
            return NULL;
        }
        if (PyTuple_GET_ITEM(item, 2) == Py_None)
            Py_RETURN_NONE;
    }
    /* The columns: each PUT's vid, key and timestamp (a StigPut is vid, key, value, timestamp, ...), and its entry. */
    PyObject *columns[4] = {PyTuple_New(count), PyTuple_New(count), PyTuple_New(count), PyTuple_New(count)};
    PyObject *runs = NULL;
    if (columns[0] == NULL || columns[1] == NULL || columns[2] == NULL || columns[3] == NULL)
        goto done;
    for (Py_ssize_t i = 0; i < count; i++) {
        PyObject *item = PyList_GET_ITEM(taken, first + i), *put = PyTuple_GET_ITEM(item, 1);
        PyObject *fields[4] = {PyTuple_GET_ITEM(put, 0), PyTuple_GET_ITEM(put, 1), PyTuple_GET_ITEM(put, 3), PyTuple_GET_ITEM(item, 2)};
        for (int c = 0; c < 4; c++)
            PyTuple_SET_ITEM(columns[c], i, Py_NewRef(fields[c]));
    }
    PyObject *vids = columns[0];
    Py_ssize_t same = 1; /* how many PUTs lead of the first one's stigmergy */
    while (same < count) {
        int equal = PyObject_RichCompareBool(PyTuple_GET_ITEM(vids, same), PyTuple_GET_ITEM(vids, 0), Py_EQ);
        if (equal < 0)
            goto done;
        if (!equal)
            break;
        same++;
    }
    if (same == count) { /* the usual case: one stigmergy, its run the columns themselves */
        PyObject *run = instance_taking(run_type, 5, (PyObject *[]){Py_NewRef(PyTuple_GET_ITEM(vids, 0)), PyLong_FromSsize_t(first),
                                                                    Py_NewRef(columns[1]), Py_NewRef(columns[2]), Py_NewRef(columns[3])});
        runs = tuple_taking(1, &run);
        goto done;
    }
    PyObject *list = PyList_New(0);
    for (Py_ssize_t begin = 0, end = 1; list != NULL && end <= count; end++) {
        int boundary = end == count;
        if (!boundary) {
            PyObject *other = PyObject_RichCompare(PyTuple_GET_ITEM(vids, end), PyTuple_GET_ITEM(vids, begin), Py_NE);
            boundary = other == NULL ? -1 : PyObject_IsTrue(other);
            Py_XDECREF(other);
        }
        if (boundary == 0)
            continue;
        PyObject *run = boundary < 0 ? NULL : instance_taking(run_type, 5, (PyObject *[]){
            Py_NewRef(PyTuple_GET_ITEM(vids, begin)), PyLong_FromSsize_t(first + begin), PyTuple_GetSlice(columns[1], begin, end),
            PyTuple_GetSlice(columns[2], begin, end), PyTuple_GetSlice(columns[3], begin, end)});
        if (run == NULL || PyList_Append(list, run) < 0)
            Py_CLEAR(list);
        Py_XDECREF(run);
        begin = end;
    }
    runs = list == NULL ? NULL : PyList_AsTuple(list);
    Py_XDECREF(list);
done:
    for (int c = 0; c < 4; c++)
        Py_XDECREF(columns[c]);
    return runs;
}

PyDoc_STRVAR(pack_packet_doc,
"pack_packet(lanes, put_lane, room, run_min, sender, seq, send_time, types) -> (bytes, packet)\n\n"
"outbox.pack_packet_in_python: take from `lanes` (an Outbox's lanes, in priority order) the first items\n"
"while their bytes fit in `room`, a lane not taken whole stopping the lanes after it, and return the\n"
"packet's bytes (messages.encode_packet's) and the packet as its receivers decode it, a types[0] (Packet)\n"
"whose `puts` are the runs (types[1], PutRun) of what `put_lane` gave, when it gave at least `run_min`\n"
"and knows each entry, else None. `sender` and `seq` are ints msgpack carries.");

static PyObject *pack_packet(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 8 || !PyList_CheckExact(args[0]) || !PyLong_CheckExact(args[2]) || !PyLong_CheckExact(args[3])
        || !PyLong_CheckExact(args[4]) || !PyLong_CheckExact(args[5]) || !PyTuple_CheckExact(args[7]) || PyTuple_GET_SIZE(args[7]) != 2) {
        PyErr_SetString(PyExc_TypeError, "pack_packet(lanes: list, put_lane: dict, room: int, run_min: int, sender: int, seq: int, "
                                         "send_time: float, types: (Packet, PutRun))");
        return NULL;
    }
    if (!tuple_types(args[7], 2)) {
        PyErr_SetString(PyExc_TypeError, "pack_packet: types are (Packet, PutRun), tuple types");
        return NULL;
    }
    PyObject *lanes = args[0], *put_lane = args[1], *sender = args[4], *seq = args[5];
    PyTypeObject *packet_type = (PyTypeObject *)PyTuple_GET_ITEM(args[7], 0), *run_type = (PyTypeObject *)PyTuple_GET_ITEM(args[7], 1);
    Py_ssize_t room = PyLong_AsSsize_t(args[2]), run_min = PyLong_AsSsize_t(args[3]);
    if (PyErr_Occurred())
        return NULL;
    unsigned char header[HEADER_MAX];
    Py_ssize_t header_size = put_array_header(header, 5);
    header[header_size++] = WIRE_VERSION;
    Py_ssize_t sender_size = put_int(header + header_size, sender);
    Py_ssize_t seq_size = sender_size < 0 ? -1 : put_int(header + header_size + sender_size, seq);
    if (seq_size < 0)
        return NULL;
    header_size += sender_size + seq_size;
    PyObject *send_time = PyNumber_Float(args[6]); /* float(send_time): the packet keeps it */
    if (send_time == NULL)
        return NULL;
    header[header_size] = 0xcb; /* float64 */
    if (PyFloat_Pack8(PyFloat_AS_DOUBLE(send_time), (char *)header + header_size + 1, 0) < 0) {
        Py_DECREF(send_time);
        return NULL;
    }
    header_size += 9;
    PyObject *taken = PyList_New(0), *puts = Py_NewRef(Py_None), *messages = NULL, *chosen = NULL, *data = NULL;
    if (taken == NULL)
        goto fail;
    for (Py_ssize_t l = 0; l < PyList_GET_SIZE(lanes); l++) {
        PyObject *lane = PyList_GET_ITEM(lanes, l);
        if (!PyDict_CheckExact(lane)) {
            PyErr_SetString(PyExc_TypeError, "pack_packet: lanes are dicts");
            goto fail;
        }
        if (PyDict_GET_SIZE(lane) == 0)
            continue;
        Py_ssize_t first = PyList_GET_SIZE(taken);
        if (take_fitting(lane, &room, taken) < 0)
            goto fail;
        if (lane == put_lane && PyList_GET_SIZE(taken) - first >= run_min) {
            Py_SETREF(puts, put_runs_of(taken, first, run_type));
            if (puts == NULL)
                goto fail;
        }
        if (PyDict_GET_SIZE(lane) > 0)
            break; /* strict priority: a waiting message is not overtaken by a lower lane */
    }
    Py_ssize_t count = PyList_GET_SIZE(taken);
    header_size += put_array_header(header + header_size, count);
    Py_ssize_t size = header_size;
    for (Py_ssize_t i = 0; i < count; i++)
        size += PyBytes_GET_SIZE(PyTuple_GET_ITEM(PyList_GET_ITEM(taken, i), 0));
    messages = PyTuple_New(count);
    chosen = PyTuple_New(count);
    data = PyBytes_FromStringAndSize(NULL, size);
    if (messages == NULL || chosen == NULL || data == NULL)
        goto fail;
    char *out = PyBytes_AS_STRING(data);
    memcpy(out, header, (size_t)header_size);
    Py_ssize_t at = header_size;
    for (Py_ssize_t i = 0; i < count; i++) {
        PyObject *item = PyList_GET_ITEM(taken, i), *bytes = PyTuple_GET_ITEM(item, 0);
        memcpy(out + at, PyBytes_AS_STRING(bytes), (size_t)PyBytes_GET_SIZE(bytes));
        at += PyBytes_GET_SIZE(bytes);
        PyTuple_SET_ITEM(chosen, i, Py_NewRef(bytes));
        PyTuple_SET_ITEM(messages, i, Py_NewRef(PyTuple_GET_ITEM(item, 1)));
    }
    Py_DECREF(taken);
    PyObject *packet = instance_taking(packet_type, 6, (PyObject *[]){Py_NewRef(sender), Py_NewRef(seq), send_time, messages, chosen, puts});
    return tuple_taking(2, (PyObject *[]){data, packet});
fail:
    Py_DECREF(send_time);
    Py_XDECREF(taken);
    Py_XDECREF(puts);
    Py_XDECREF(messages);
    Py_XDECREF(chosen);
    Py_XDECREF(data);
    return NULL;
}

/* -- MessageBytes: each message's wire bytes, sliced from a decoded packet ---------------- */

/* Read a `width`-byte big-endian length at *pos (moved past it); -1 if the buffer ends first. */
static int read_length(const unsigned char *buf, Py_ssize_t *pos, Py_ssize_t end, int width, Py_ssize_t *length)
{
    if (end - *pos < width)
        return -1;
    Py_ssize_t value = 0;
    for (int i = 0; i < width; i++)
        value = (value << 8) | buf[*pos + i];
    *pos += width;
    *length = value;
    return 0;
}

/* The position after `count` msgpack objects starting at `pos`; -1 if they do not end within `end`. */
static Py_ssize_t skip_objects(const unsigned char *buf, Py_ssize_t pos, Py_ssize_t end, Py_ssize_t count)
{
    /* Fixed payload sizes of 0xc0..0xdf (after the type byte); -1 marks the types whose size is read. */
    static const signed char payload[32] = {0, -1, 0, 0, -1, -1, -1, -1, -1, -1, 4, 8, 1, 2, 4, 8,
                                            1, 2, 4, 8, 2, 3, 5, 9, 17, -1, -1, -1, -1, -1, -1, -1};
    while (count > 0) {
        if (pos >= end || count > end - pos) /* every object takes at least a byte */
            return -1;
        unsigned char type = buf[pos++];
        count--;
        Py_ssize_t size = 0, length = 0;
        if (type <= 0x7f || type >= 0xe0) { /* positive or negative fixint */
            continue;
        } else if (type <= 0x8f) {
            count += 2 * (Py_ssize_t)(type & 0x0f);
            continue;
        } else if (type <= 0x9f) {
            count += type & 0x0f;
            continue;
        } else if (type <= 0xbf) {
            size = type & 0x1f;
        } else if (payload[type - 0xc0] >= 0) {
            size = payload[type - 0xc0];
        } else {
            switch (type) {
            case 0xc4: case 0xd9: if (read_length(buf, &pos, end, 1, &size) < 0) return -1; break; /* bin8, str8 */
            case 0xc5: case 0xda: if (read_length(buf, &pos, end, 2, &size) < 0) return -1; break; /* bin16, str16 */
            case 0xc6: case 0xdb: if (read_length(buf, &pos, end, 4, &size) < 0) return -1; break; /* bin32, str32 */
            case 0xc7: if (read_length(buf, &pos, end, 1, &size) < 0) return -1; size++; break; /* ext8: + its type byte */
            case 0xc8: if (read_length(buf, &pos, end, 2, &size) < 0) return -1; size++; break;
            case 0xc9: if (read_length(buf, &pos, end, 4, &size) < 0) return -1; size++; break;
            case 0xdc: if (read_length(buf, &pos, end, 2, &length) < 0) return -1; count += length; break; /* array16 */
            case 0xdd: if (read_length(buf, &pos, end, 4, &length) < 0) return -1; count += length; break;
            case 0xde: if (read_length(buf, &pos, end, 2, &length) < 0) return -1; count += 2 * length; break; /* map16 */
            case 0xdf: if (read_length(buf, &pos, end, 4, &length) < 0) return -1; count += 2 * length; break;
            default: return -1; /* 0xc1: never used */
            }
        }
        if (size > end - pos)
            return -1;
        pos += size;
    }
    return pos;
}

/* Read an array header at *pos (moved past it) into *items; -1 if there is none. */
static int read_array_header(const unsigned char *buf, Py_ssize_t *pos, Py_ssize_t end, Py_ssize_t *items)
{
    if (*pos >= end)
        return -1;
    unsigned char type = buf[(*pos)++];
    if (type >= 0x90 && type <= 0x9f) {
        *items = type & 0x0f;
        return 0;
    }
    if (type == 0xdc || type == 0xdd)
        return read_length(buf, pos, end, type == 0xdc ? 2 : 4, items);
    return -1;
}

typedef struct {
    PyObject_VAR_HEAD      /* ob_size: the number of messages */
    PyObject *data;        /* the packet's bytes */
    Py_ssize_t offsets[1]; /* ob_size + 1 offsets into data: message i is data[offsets[i]:offsets[i + 1]] */
} MessageBytes;

static PyTypeObject MessageBytesType;

PyDoc_STRVAR(message_bytes_doc,
"message_bytes(packet) -> MessageBytes | None\n\n"
"Each message's wire bytes in `packet` (the msgpack array [version, sender, seq, send_time, messages]), as\n"
"a sequence whose item i is a new bytes slice of message i, made only when asked for; None if `packet` is\n"
"not such an array, exactly. For a packet that decoded: its relays are sent on as they came.");

static PyObject *message_bytes(PyObject *module, PyObject *data)
{
    if (!PyBytes_CheckExact(data)) {
        PyErr_SetString(PyExc_TypeError, "message_bytes(packet: bytes)");
        return NULL;
    }
    const unsigned char *buf = (const unsigned char *)PyBytes_AS_STRING(data);
    Py_ssize_t end = PyBytes_GET_SIZE(data), pos = 0, items = 0, count = 0;
    if (read_array_header(buf, &pos, end, &items) < 0 || items != 5 || (pos = skip_objects(buf, pos, end, 4)) < 0
        || read_array_header(buf, &pos, end, &count) < 0 || count > end - pos)
        Py_RETURN_NONE;
    MessageBytes *slices = PyObject_NewVar(MessageBytes, &MessageBytesType, count + 1);
    if (slices == NULL)
        return NULL;
    Py_SET_SIZE(slices, count);
    slices->data = Py_NewRef(data);
    for (Py_ssize_t i = 0; i < count && pos >= 0; i++) {
        slices->offsets[i] = pos;
        pos = skip_objects(buf, pos, end, 1);
    }
    if (pos != end) { /* a message ran past the end, or bytes follow the array */
        Py_DECREF(slices);
        Py_RETURN_NONE;
    }
    slices->offsets[count] = end;
    return (PyObject *)slices;
}

static Py_ssize_t message_bytes_length(MessageBytes *slices)
{
    return Py_SIZE(slices);
}

static PyObject *message_bytes_item(MessageBytes *slices, Py_ssize_t i)
{
    if (i < 0 || i >= Py_SIZE(slices)) {
        PyErr_SetString(PyExc_IndexError, "MessageBytes index out of range");
        return NULL;
    }
    return PyBytes_FromStringAndSize(PyBytes_AS_STRING(slices->data) + slices->offsets[i], slices->offsets[i + 1] - slices->offsets[i]);
}

static void message_bytes_dealloc(MessageBytes *slices)
{
    Py_DECREF(slices->data);
    PyObject_Free(slices);
}

static PySequenceMethods message_bytes_sequence = {
    .sq_length = (lenfunc)message_bytes_length,
    .sq_item = (ssizeargfunc)message_bytes_item,
};

static PyTypeObject MessageBytesType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "swarmrt.runtime._speedups.MessageBytes",
    .tp_basicsize = offsetof(MessageBytes, offsets),
    .tp_itemsize = sizeof(Py_ssize_t),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "A decoded packet's messages' wire bytes, sliced when asked for (message_bytes).",
    .tp_as_sequence = &message_bytes_sequence,
    .tp_dealloc = (destructor)message_bytes_dealloc,
};

/* -- EntryReader: VirtualStigmergy.entry at C speed ------------------------------------- */

typedef struct {
    PyObject_HEAD
    PyObject *entries;     /* the stigmergy's dict of key -> Entry, read at every call */
    PyObject *host;        /* its robot's runtime: `host.time` is the reader's clock */
    PyTypeObject *info;    /* EntryInfo, the named tuple returned */
    vectorcallfunc vectorcall;
} EntryReader;

static PyObject *time_name; /* "time", interned once */

/* reader(key) -> EntryInfo | None: the entry of `key` with its age, None if unknown or removed. */
static PyObject *entry_reader_call(PyObject *callable, PyObject *const *args, size_t nargsf, PyObject *kwnames)
{
    EntryReader *reader = (EntryReader *)callable;
    if (PyVectorcall_NARGS(nargsf) != 1 || kwnames != NULL) {
        PyErr_SetString(PyExc_TypeError, "entry(key) takes exactly one argument");
        return NULL;
    }
    if (!PyLong_CheckExact(args[0]) && !PyUnicode_CheckExact(args[0])) { /* as stigmergy._check_key */
        PyErr_Format(PyExc_TypeError, "stigmergy keys are int or str (what the radio carries), got %s",
                     Py_TYPE(args[0])->tp_name);
        return NULL;
    }
    PyObject *entry = PyDict_GetItemWithError(reader->entries, args[0]); /* borrowed */
    if (entry == NULL) {
        if (PyErr_Occurred())
            return NULL;
        Py_RETURN_NONE;
    }
    if (!PyTuple_Check(entry) || PyTuple_GET_SIZE(entry) != 4) {
        PyErr_SetString(PyExc_TypeError, "entry: entries are (value, timestamp, writer, origin_time) tuples");
        return NULL;
    }
    if (PyTuple_GET_ITEM(entry, 0) == Py_None)
        Py_RETURN_NONE;
    Py_INCREF(entry); /* held: reading the clock may run Python code */
    PyObject *now = PyObject_GetAttr(reader->host, time_name);
    PyObject *age = now == NULL ? NULL : PyNumber_Subtract(now, PyTuple_GET_ITEM(entry, 3));
    Py_XDECREF(now);
    PyObject *info = age == NULL ? NULL : reader->info->tp_alloc(reader->info, 5);
    if (info == NULL) {
        Py_XDECREF(age);
        Py_DECREF(entry);
        return NULL;
    }
    for (Py_ssize_t i = 0; i < 4; i++) {
        Py_INCREF(PyTuple_GET_ITEM(entry, i));
        PyTuple_SET_ITEM(info, i, PyTuple_GET_ITEM(entry, i));
    }
    PyTuple_SET_ITEM(info, 4, age);
    Py_DECREF(entry);
    return info;
}

static PyObject *entry_reader_new(PyTypeObject *type, PyObject *args, PyObject *kwargs)
{
    PyObject *entries, *host, *info;
    if (kwargs != NULL && PyDict_GET_SIZE(kwargs) != 0) {
        PyErr_SetString(PyExc_TypeError, "EntryReader(entries, host, info_type) takes no keywords");
        return NULL;
    }
    if (!PyArg_ParseTuple(args, "O!OO!:EntryReader", &PyDict_Type, &entries, &host, &PyType_Type, &info))
        return NULL;
    if (!PyType_IsSubtype((PyTypeObject *)info, &PyTuple_Type)) {
        PyErr_SetString(PyExc_TypeError, "EntryReader: info_type must be a tuple type");
        return NULL;
    }
    EntryReader *reader = (EntryReader *)type->tp_alloc(type, 0);
    if (reader == NULL)
        return NULL;
    Py_INCREF(entries);
    Py_INCREF(host);
    Py_INCREF(info);
    reader->entries = entries;
    reader->host = host;
    reader->info = (PyTypeObject *)info;
    reader->vectorcall = entry_reader_call;
    return (PyObject *)reader;
}

static int entry_reader_traverse(EntryReader *reader, visitproc visit, void *arg)
{
    Py_VISIT(reader->entries);
    Py_VISIT(reader->host); /* host -> stigmergy -> this reader -> host: a cycle the collector must see */
    Py_VISIT(reader->info);
    return 0;
}

static int entry_reader_clear(EntryReader *reader)
{
    Py_CLEAR(reader->entries);
    Py_CLEAR(reader->host);
    Py_CLEAR(reader->info);
    return 0;
}

static void entry_reader_dealloc(EntryReader *reader)
{
    PyObject_GC_UnTrack(reader);
    entry_reader_clear(reader);
    Py_TYPE(reader)->tp_free((PyObject *)reader);
}

PyDoc_STRVAR(entry_reader_doc,
"EntryReader(entries, host, info_type)(key) -> info_type | None\n\n"
"VirtualStigmergy.entry over the dict `entries`: the entry of `key` and its age (host.time minus its\n"
"origin_time) as an info_type, or None if the key is unknown or removed.");

static PyTypeObject EntryReaderType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "swarmrt.runtime._speedups.EntryReader",
    .tp_basicsize = sizeof(EntryReader),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_GC | Py_TPFLAGS_HAVE_VECTORCALL,
    .tp_doc = entry_reader_doc,
    .tp_new = entry_reader_new,
    .tp_call = PyVectorcall_Call,
    .tp_vectorcall_offset = offsetof(EntryReader, vectorcall),
    .tp_traverse = (traverseproc)entry_reader_traverse,
    .tp_clear = (inquiry)entry_reader_clear,
    .tp_dealloc = (destructor)entry_reader_dealloc,
};

/* -- The receive loop: receive.accept_packets and receive.handle_messages at C speed ------------- */

/* Attribute and counter names, interned once (PyInit). */
static PyObject *entries_name, *present_name, *vid_name, *receive_put_name, *receive_query_name, *receive_from_conflict_name;
static PyObject *dropped_oversize_name; /* the stats counter "messages_dropped_oversize" */

PyDoc_STRVAR(accept_packets_doc,
"accept_packets(inbox, decode, malformed_error, packet_type, neighbor_type) -> (accepted, table, malformed)\n\n"
"receive.accept_packets_in_python: the inbox's deliveries (sender, distance, azimuth, sent, arrival, packet)\n"
"whose packet is a packet_type, or decodes by decode(packet) without raising malformed_error, and names its\n"
"sender: the packets in a list, in order, and a dict sender -> neighbor_type(sender, distance, azimuth);\n"
"`malformed` counts the others.");

static PyObject *accept_packets(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 5 || !PyCallable_Check(args[1]) || !PyExceptionClass_Check(args[2]) || !PyType_Check(args[3]) || !PyType_Check(args[4])
        || !PyType_IsSubtype((PyTypeObject *)args[4], &PyTuple_Type)) {
        PyErr_SetString(PyExc_TypeError, "accept_packets(inbox, decode, malformed_error: exception type, packet_type: type, "
                                         "neighbor_type: tuple type)");
        return NULL;
    }
    PyObject *decode = args[1], *malformed_error = args[2];
    PyTypeObject *packet_type = (PyTypeObject *)args[3], *neighbor_type = (PyTypeObject *)args[4];
    PyObject *inbox = PySequence_Fast(args[0], "accept_packets: the inbox is an iterable of deliveries");
    if (inbox == NULL)
        return NULL;
    PyObject *accepted = PyList_New(0), *table = PyDict_New();
    Py_ssize_t malformed = 0;
    if (accepted == NULL || table == NULL)
        goto fail;
    for (Py_ssize_t n = 0; n < PySequence_Fast_GET_SIZE(inbox); n++) {
        PyObject *delivery = PySequence_Fast(PySequence_Fast_GET_ITEM(inbox, n), "accept_packets: a delivery is a tuple");
        if (delivery == NULL)
            goto fail;
        if (PySequence_Fast_GET_SIZE(delivery) != 6) {
            Py_DECREF(delivery);
            PyErr_SetString(PyExc_ValueError, "accept_packets: a delivery is (sender, distance, azimuth, sent, arrival, packet)");
            goto fail;
        }
        PyObject *sender = PySequence_Fast_GET_ITEM(delivery, 0), *packet = PySequence_Fast_GET_ITEM(delivery, 5);
        Py_INCREF(packet);
        if (!PyObject_TypeCheck(packet, packet_type)) {
            Py_SETREF(packet, PyObject_CallOneArg(decode, packet));
            if (packet == NULL) {
                if (!PyErr_ExceptionMatches(malformed_error)) {
                    Py_DECREF(delivery);
                    goto fail;
                }
                PyErr_Clear();
                malformed++;
                Py_DECREF(delivery);
                continue;
            }
        }
        PyObject *named = PySequence_GetItem(packet, 0); /* the sender the packet names */
        int other = named == NULL ? -1 : PyObject_RichCompareBool(named, sender, Py_NE);
        Py_XDECREF(named);
        PyObject *neighbor = other == 0 ? neighbor_type->tp_alloc(neighbor_type, 3) : NULL;
        if (neighbor != NULL)
            for (Py_ssize_t f = 0; f < 3; f++)
                PyTuple_SET_ITEM(neighbor, f, Py_NewRef(PySequence_Fast_GET_ITEM(delivery, f)));
        int ok = other == 1 || (neighbor != NULL && PyDict_SetItem(table, sender, neighbor) == 0 && PyList_Append(accepted, packet) == 0);
        malformed += other == 1; /* a robot may only speak as itself */
        Py_XDECREF(neighbor);
        Py_DECREF(packet);
        Py_DECREF(delivery);
        if (!ok)
            goto fail;
    }
    Py_DECREF(inbox);
    return tuple_taking(3, (PyObject *[]){accepted, table, PyLong_FromSsize_t(malformed)});
fail:
    Py_DECREF(inbox);
    Py_XDECREF(accepted);
    Py_XDECREF(table);
    return NULL;
}

/* stigmergies[vid], made by make_stigmergy(vid) when new: a new reference, NULL with an exception set. */
static PyObject *stigmergy_of(PyObject *stigmergies, PyObject *make_stigmergy, PyObject *vid)
{
    PyObject *stigmergy = PyDict_GetItemWithError(stigmergies, vid); /* borrowed */
    if (stigmergy != NULL)
        return Py_NewRef(stigmergy);
    return PyErr_Occurred() ? NULL : PyObject_CallOneArg(make_stigmergy, vid);
}

/* counter[name] += amount on a stats Counter (a missing counter is 0); -1 with an exception set. */
static int count_up(PyObject *stats, PyObject *name, Py_ssize_t amount)
{
    PyObject *was = PyObject_GetItem(stats, name), *by = PyLong_FromSsize_t(amount);
    PyObject *now = was == NULL || by == NULL ? NULL : PyNumber_Add(was, by);
    int result = now == NULL ? -1 : PyObject_SetItem(stats, name, now);
    Py_XDECREF(was);
    Py_XDECREF(by);
    Py_XDECREF(now);
    return result;
}

/* VirtualStigmergy.receive_run(run, messages, encoded) of `stigmergy`, whose host's out-queue relays by
 * `relay` and counts in `stats`; `types` is receive.MESSAGE_TYPES. 0, or -1 with an exception set. */
static int receive_run(PyObject *stigmergy, PyObject *run, PyObject *messages, PyObject *encoded, PyObject *types,
                       PyObject *relay, PyObject *stats)
{
    if (!PyTuple_Check(run) || PyTuple_GET_SIZE(run) != 5 || !PyTuple_Check(PyTuple_GET_ITEM(run, 2))) {
        PyErr_SetString(PyExc_TypeError, "handle_messages: a run is a PutRun (vid, start, keys, timestamps, entries)");
        return -1;
    }
    PyObject *start = PyTuple_GET_ITEM(run, 1), *keys = PyTuple_GET_ITEM(run, 2), *entries = PyTuple_GET_ITEM(run, 4);
    Py_ssize_t first = PyLong_AsSsize_t(start), count = PyTuple_GET_SIZE(keys);
    if (first == -1 && PyErr_Occurred())
        return -1;
    int lazy = entries == Py_None; /* the run's messages are raw PUTs, built as stored */
    PyObject *given = lazy ? PySequence_GetSlice(messages, first, first + count) : Py_NewRef(entries);
    PyObject *stored = given == NULL ? NULL : PyObject_GetAttr(stigmergy, entries_name);
    PyObject *result = NULL;
    if (stored != NULL) {
        PyObject *call[5] = {stored, keys, PyTuple_GET_ITEM(run, 3), given, PyTuple_GET_ITEM(types, 3)};
        result = store_newer(NULL, call, lazy ? 5 : 4);
    }
    Py_XDECREF(stored);
    Py_XDECREF(given);
    if (result == NULL)
        return -1;
    /* (stop, present_change, indices, stored_entries), as store_newer builds it */
    Py_ssize_t stop = PyLong_AsSsize_t(PyTuple_GET_ITEM(result, 0));
    PyObject *change = PyTuple_GET_ITEM(result, 1), *indices = PyTuple_GET_ITEM(result, 2);
    int ok = 1;
    if (PyObject_IsTrue(change)) {
        PyObject *present = PyObject_GetAttr(stigmergy, present_name);
        PyObject *now = present == NULL ? NULL : PyNumber_Add(present, change);
        ok = now != NULL && PyObject_SetAttr(stigmergy, present_name, now) == 0;
        Py_XDECREF(present);
        Py_XDECREF(now);
    }
    if (ok && PyList_GET_SIZE(indices) > 0) {
        PyObject *vid = PyObject_GetAttr(stigmergy, vid_name);
        PyObject *call[8] = {vid, keys, indices, start, messages, encoded, PyTuple_GET_ITEM(result, 3),
                             lazy ? PyTuple_GET_ITEM(types, 1) : Py_None};
        PyObject *dropped = vid == NULL ? NULL : PyObject_Vectorcall(relay, call, 8, NULL);
        Py_XDECREF(vid);
        Py_ssize_t too_large = dropped == NULL ? -1 : PyLong_AsSsize_t(dropped);
        Py_XDECREF(dropped);
        ok = !(too_large == -1 && PyErr_Occurred()) && (too_large == 0 || count_up(stats, dropped_oversize_name, too_large) == 0);
    }
    if (ok && stop < count) {
        PyObject *at = PyTuple_GET_ITEM(result, 0);
        PyObject *call[5] = {stigmergy, run, messages, encoded, at};
        PyObject *done = PyObject_VectorcallMethod(receive_from_conflict_name, call, 5 | PY_VECTORCALL_ARGUMENTS_OFFSET, NULL);
        ok = done != NULL;
        Py_XDECREF(done);
    }
    Py_DECREF(result);
    return ok ? 0 : -1;
}

/* One message of a packet from `sender` (not in a run) to its handler; 0, or -1 with an exception set. */
static int handle_message(PyObject *message, PyObject *encoded, Py_ssize_t i, PyObject *sender, PyObject *const *args)
{
    PyObject *types = args[1], *stigmergies = args[2], *make_stigmergy = args[3], *listeners = args[4], *receive_other = args[5];
    PyTypeObject *kind = Py_TYPE(message);
    if (kind == (PyTypeObject *)PyTuple_GET_ITEM(types, 0)) { /* a broadcast (topic, value) */
        PyObject *listener = PyDict_GetItemWithError(listeners, PyTuple_GET_ITEM(message, 0)); /* borrowed */
        if (listener == NULL)
            return PyErr_Occurred() ? -1 : 0;
        Py_INCREF(listener); /* held: it may ignore its topic */
        PyObject *call[3] = {PyTuple_GET_ITEM(message, 0), PyTuple_GET_ITEM(message, 1), sender};
        PyObject *done = PyObject_Vectorcall(listener, call, 3, NULL);
        Py_DECREF(listener);
        Py_XDECREF(done);
        return done == NULL ? -1 : 0;
    }
    if (kind == (PyTypeObject *)PyTuple_GET_ITEM(types, 1) || kind == (PyTypeObject *)PyTuple_GET_ITEM(types, 2)) {
        int put = kind == (PyTypeObject *)PyTuple_GET_ITEM(types, 1); /* else a query */
        PyObject *stigmergy = stigmergy_of(stigmergies, make_stigmergy, PyTuple_GET_ITEM(message, 0));
        if (stigmergy == NULL)
            return -1;
        int effect = STORE;
        if (put) { /* skipped if it changes nothing here: a copy Buzz floods on */
            PyObject *stored = PyObject_GetAttr(stigmergy, entries_name);
            PyObject *local = stored == NULL ? NULL : PyDict_GetItemWithError(stored, PyTuple_GET_ITEM(message, 1));
            if (local != NULL) {
                Py_INCREF(local);
                effect = tuple_of(local, 3) ? effect_on(local, PyTuple_GET_ITEM(message, 3), PyTuple_GET_ITEM(message, 4)) : -1;
                if (effect == -1 && !PyErr_Occurred())
                    PyErr_SetString(PyExc_TypeError, "handle_messages: entries are (value, timestamp, writer, origin_time) tuples");
                Py_DECREF(local);
            } else if (stored == NULL || PyErr_Occurred()) {
                effect = -1;
            }
            Py_XDECREF(stored);
        }
        PyObject *done = NULL;
        if (effect > 0) {
            PyObject *bytes = put ? PySequence_GetItem(encoded, i) : NULL;
            PyObject *call[3] = {stigmergy, message, bytes};
            if (!put || bytes != NULL)
                done = PyObject_VectorcallMethod(put ? receive_put_name : receive_query_name, call, (put ? 3 : 2) | PY_VECTORCALL_ARGUMENTS_OFFSET, NULL);
            Py_XDECREF(bytes);
        }
        Py_DECREF(stigmergy);
        Py_XDECREF(done);
        return effect == 0 || done != NULL ? 0 : -1;
    }
    PyObject *call[2] = {message, sender};
    PyObject *done = PyObject_Vectorcall(receive_other, call, 2, NULL);
    Py_XDECREF(done);
    return done == NULL ? -1 : 0;
}

static PyObject *not_encoded; /* (None,): a packet without its messages' bytes has None for each */

PyDoc_STRVAR(handle_messages_doc,
"handle_messages(accepted, types, stigmergies, make_stigmergy, listeners, receive_other, relay, stats) -> messages\n\n"
"receive.handle_messages_in_python: each message of the accepted packets to its handler, in order, with a run\n"
"of PUTs handled here as its stigmergy's receive_run handles it, its relays queued by `relay` (the runtime's)\n"
"and counted in `stats`; returns how many messages there were.");

static PyObject *handle_messages(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 8 || !PyList_CheckExact(args[0]) || !PyTuple_CheckExact(args[1]) || PyTuple_GET_SIZE(args[1]) != 4
        || !PyDict_Check(args[2]) || !PyDict_Check(args[4]) || !PyCallable_Check(args[6])) {
        PyErr_SetString(PyExc_TypeError, "handle_messages(accepted: list, types: MESSAGE_TYPES, stigmergies: dict, make_stigmergy, "
                                         "listeners: dict, receive_other, relay, stats)");
        return NULL;
    }
    if (!tuple_types(args[1], 4)) {
        PyErr_SetString(PyExc_TypeError, "handle_messages: types are (Broadcast, StigPut, StigQuery, Entry), tuple types");
        return NULL;
    }
    PyObject *accepted = args[0], *types = args[1], *stigmergies = args[2], *make_stigmergy = args[3], *relay = args[6], *stats = args[7];
    Py_ssize_t received = 0;
    for (Py_ssize_t p = 0; p < PyList_GET_SIZE(accepted); p++) {
        PyObject *packet = PyList_GET_ITEM(accepted, p);
        if (!PyTuple_Check(packet) || PyTuple_GET_SIZE(packet) != 6 || !PyTuple_Check(PyTuple_GET_ITEM(packet, 3))) {
            PyErr_SetString(PyExc_TypeError, "handle_messages: accepted packets are Packets");
            return NULL;
        }
        Py_INCREF(packet); /* held while its handlers run: they may change `accepted` */
        PyObject *sender = PyTuple_GET_ITEM(packet, 0), *messages = PyTuple_GET_ITEM(packet, 3), *puts = PyTuple_GET_ITEM(packet, 5);
        Py_ssize_t count = PyTuple_GET_SIZE(messages);
        received += count;
        int has_bytes = PyObject_IsTrue(PyTuple_GET_ITEM(packet, 4));
        PyObject *encoded = has_bytes < 0 ? NULL : has_bytes ? Py_NewRef(PyTuple_GET_ITEM(packet, 4)) : PySequence_Repeat(not_encoded, count);
        int ok = encoded != NULL && (puts == Py_None || PyTuple_Check(puts));
        if (encoded != NULL && !ok)
            PyErr_SetString(PyExc_TypeError, "handle_messages: a packet's puts are a tuple of runs, or None");
        Py_ssize_t runs = ok && puts != Py_None ? PyTuple_GET_SIZE(puts) : 0, r = 0, i = 0;
        while (ok && i < count) {
            PyObject *run = r < runs ? PyTuple_GET_ITEM(puts, r) : NULL;
            Py_ssize_t start = -1;
            if (run != NULL) {
                if (!PyTuple_Check(run) || PyTuple_GET_SIZE(run) != 5 || !PyTuple_Check(PyTuple_GET_ITEM(run, 2))) {
                    PyErr_SetString(PyExc_TypeError, "handle_messages: a run is a PutRun (vid, start, keys, timestamps, entries)");
                    ok = 0;
                    break;
                }
                start = PyLong_AsSsize_t(PyTuple_GET_ITEM(run, 1));
                if (start == -1 && PyErr_Occurred()) {
                    ok = 0;
                    break;
                }
            }
            if (run != NULL && i == start) {
                PyObject *stigmergy = stigmergy_of(stigmergies, make_stigmergy, PyTuple_GET_ITEM(run, 0));
                ok = stigmergy != NULL && receive_run(stigmergy, run, messages, encoded, types, relay, stats) == 0;
                Py_XDECREF(stigmergy);
                i += PyTuple_GET_SIZE(PyTuple_GET_ITEM(run, 2));
                r++;
                continue;
            }
            ok = handle_message(PyTuple_GET_ITEM(messages, i), encoded, i, sender, args) == 0;
            i++;
        }
        Py_XDECREF(encoded);
        Py_DECREF(packet);
        if (!ok)
            return NULL;
    }
    return PyLong_FromSsize_t(received);
}

static PyMethodDef methods[] = {
    {"put_lane", (PyCFunction)(void (*)(void))put_lane, METH_FASTCALL, put_lane_doc},
    {"store_newer", (PyCFunction)(void (*)(void))store_newer, METH_FASTCALL, store_newer_doc},
    {"queue_relays", (PyCFunction)(void (*)(void))queue_relays, METH_FASTCALL, queue_relays_doc},
    {"queue_message", (PyCFunction)(void (*)(void))queue_message, METH_FASTCALL, queue_message_doc},
    {"pack_packet", (PyCFunction)(void (*)(void))pack_packet, METH_FASTCALL, pack_packet_doc},
    {"put_entry", (PyCFunction)(void (*)(void))put_entry, METH_FASTCALL, put_entry_doc},
    {"push_broadcast", (PyCFunction)(void (*)(void))push_broadcast, METH_FASTCALL, push_broadcast_doc},
    {"message_bytes", (PyCFunction)message_bytes, METH_O, message_bytes_doc},
    {"accept_packets", (PyCFunction)(void (*)(void))accept_packets, METH_FASTCALL, accept_packets_doc},
    {"handle_messages", (PyCFunction)(void (*)(void))handle_messages, METH_FASTCALL, handle_messages_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef speedups = {
    .m_base = PyModuleDef_HEAD_INIT,
    .m_name = "swarmrt.runtime._speedups",
    .m_doc = "Optional C speedups of the runtime's receive path and out-queue.",
    .m_size = -1,
    .m_methods = methods,
};

PyMODINIT_FUNC PyInit__speedups(void)
{
    time_name = PyUnicode_InternFromString("time");
    entries_name = PyUnicode_InternFromString("entries");
    present_name = PyUnicode_InternFromString("present");
    vid_name = PyUnicode_InternFromString("vid");
    receive_put_name = PyUnicode_InternFromString("receive_put");
    receive_query_name = PyUnicode_InternFromString("receive_query");
    receive_from_conflict_name = PyUnicode_InternFromString("receive_from_conflict");
    dropped_oversize_name = PyUnicode_InternFromString("messages_dropped_oversize");
    not_encoded = PyTuple_Pack(1, Py_None);
    if (time_name == NULL || entries_name == NULL || present_name == NULL || vid_name == NULL || receive_put_name == NULL
        || receive_query_name == NULL || receive_from_conflict_name == NULL || dropped_oversize_name == NULL || not_encoded == NULL || PyType_Ready(&EntryReaderType) < 0 || PyType_Ready(&MessageBytesType) < 0)
        return NULL;
    PyObject *module = PyModule_Create(&speedups);
    if (module == NULL)
        return NULL;
    Py_INCREF(&EntryReaderType);
    if (PyModule_AddObject(module, "EntryReader", (PyObject *)&EntryReaderType) < 0) {
        Py_DECREF(&EntryReaderType);
        Py_DECREF(module);
        return NULL;
    }
    return module;
}
