"""Traced programs kept on disk, beside JAX's persistent compilation cache.

JAX's persistent cache keeps compiled executables, but a new process still traces and lowers
every jitted function to StableHLO before it can look its executable up. In a warm `hbmjax
sweep` that was more than half of the command (cProfile, 2-core CPU: 13 s of 23 s
in `pjit` cache misses, against 8 s of execution). `jit` wraps a module-level function like
`eqx.filter_jit`; while the store is on it keeps each traced program (`jax.export`, serialized
StableHLO) in a file, and a later process calls the stored program instead of tracing the
Python function again (its executable then comes from JAX's cache as before).

The store is on whenever JAX's persistent compilation cache is (`enable_compilation_cache`, or
`JAX_COMPILATION_CACHE_DIR` set): its folder is `hbmjax-programs/` inside JAX's cache folder.
`HBMJAX_PROGRAM_CACHE=off` turns it off, `HBMJAX_PROGRAM_CACHE=FOLDER` moves it. A program is
stored and looked up under a SHA-256 key of everything its trace depends on (module-level
constants are part of the source: a value patched into a module at run time is not seen, as
`jax.jit` does not see it either once a function is compiled):
- the function (module and qualified name) and the source of every hbmjax module;
- the versions of Python, jax, jaxlib, equinox and numpy, float64 on or off, the backend and
  its device count;
- the pytree structure of the arguments (node types and their static data);
- every non-array leaf's value;
- every array's shape, dtype and weak type.

A call is traced as by `eqx.filter_jit` instead (nothing stored) when any part cannot be keyed
exactly: a pytree node or function defined outside hbmjax (a user's own nonlinearity class or
function: its source is not in the key), a closure, an object without an exact encoding, an
argument that is a tracer (a call inside another `jit`, `vmap` or `grad`: it is inlined there),
or several devices. Files are written whole (a temporary file, then an atomic rename); a file
that cannot be read is traced again and rewritten. `prune` keeps the folder under `MAX_BYTES`.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import json
import logging
import os
import sys

import equinox as eqx
import jax
import numpy as np

_OFF = {"", "0", "off", "none", "false", "no"}
_SUFFIX = ".program"
_MAGIC = b"HBMJAXP1"
MAX_BYTES = 1 * 2**30
PRUNE_EVERY_S = 3600.0


_log = logging.getLogger("hbmjax.programs")


class _Uncacheable(Exception):
    pass


_ARRAY = object()  # in a program's output leaves: an array the program returns


def store_dir() -> str | None:
    """The folder of stored programs, or None while the store is off: `$HBMJAX_PROGRAM_CACHE`
    if it names a folder (`off`, `0`, `none` or empty: no store), else `hbmjax-programs/` in
    JAX's persistent compilation cache folder while that cache is on."""
    if not _can_serialize():
        return None
    env = os.environ.get("HBMJAX_PROGRAM_CACHE")
    if env is not None:
        return None if env.strip().lower() in _OFF else os.path.abspath(os.path.expanduser(env))
    d = jax.config.jax_compilation_cache_dir
    return os.path.join(d, "hbmjax-programs") if d else None


@functools.cache
def _can_serialize() -> bool:
    try:  # jax.export's serialization needs the flatbuffers package (a dependency of hbmjax)
        importlib.import_module("jax._src.export.serialization")
    except ImportError:
        return False
    return True


@functools.cache
def _source_hash() -> str:
    h = hashlib.sha256()
    pkg = os.path.dirname(os.path.abspath(__file__))
    for name in sorted(os.listdir(pkg)):
        if name.endswith(".py"):
            h.update(name.encode())
            with open(os.path.join(pkg, name), "rb") as f:
                h.update(f.read())
    return h.hexdigest()


def _environment() -> list:
    import jaxlib

    return [sys.version, jax.__version__, jaxlib.__version__, eqx.__version__, np.__version__,
            bool(jax.config.jax_enable_x64), str(jax.config.jax_default_matmul_precision),
            str(jax.config.jax_numpy_dtype_promotion), jax.default_backend(), jax.device_count()]


# -- exact encodings of pytree structure and static values -------------------------------------

_BUILTIN_NODES = {tuple: "tuple", list: "list", dict: "dict", type(None): "None"}
_BUILTIN_BY_NAME = {v: k for k, v in _BUILTIN_NODES.items()}


def _own(obj) -> bool:
    mod = getattr(obj, "__module__", None) or ""
    qual = getattr(obj, "__qualname__", "")
    return (mod == "hbmjax" or mod.startswith("hbmjax.")) and "<locals>" not in qual


def _resolve(name: str):
    mod, qual = name.split(":")
    obj = importlib.import_module(mod)
    for part in qual.split("."):
        obj = getattr(obj, part)
    return obj


def _type_name(t) -> str:
    if t in _BUILTIN_NODES:
        return _BUILTIN_NODES[t]
    if isinstance(t, type) and _own(t):
        return f"{t.__module__}:{t.__qualname__}"
    raise _Uncacheable(f"pytree node type {t!r} is not an hbmjax type")


@functools.cache
def _missing():
    """equinox's sentinel in the static data of every Module."""
    class _P(eqx.Module):
        a: int = eqx.field(static=True)

    return jax.tree_util.tree_structure(_P(1)).node_data()[1][0]


def _enc(v):
    """An exact JSON encoding of a static value (tagged where JSON would conflate types)."""
    t = type(v)
    if v is None or t in (bool, int, str):
        return v
    if t is float:
        return {"f": v.hex()}
    if t is tuple:
        return {"T": [_enc(x) for x in v]}
    if t is list:
        return {"L": [_enc(x) for x in v]}
    if t is dict:
        return {"D": [[_enc(k), _enc(x)] for k, x in v.items()]}
    if t is complex:
        return {"c": [v.real.hex(), v.imag.hex()]}
    if v is _missing():
        return {"M": 1}
    if isinstance(v, np.dtype):
        return {"dt": v.str}
    if isinstance(v, type):
        return {"ty": _type_name(v)}
    if isinstance(v, eqx.Module):  # a Module in static data (a static field): its structure and leaves
        leaves, td = jax.tree_util.tree_flatten(v)
        return {"pt": [_enc_tree(td), [_enc(x) for x in leaves]]}
    if callable(v) and getattr(v, "__closure__", None) is None and _own(v) and t.__name__ == "function":
        if _resolve(f"{v.__module__}:{v.__qualname__}") is not v:
            raise _Uncacheable(f"{v!r} is not its module's attribute")
        return {"fn": f"{v.__module__}:{v.__qualname__}"}
    raise _Uncacheable(f"no exact encoding of {t.__name__} {v!r}")


def _dec(e):
    if e is None or type(e) in (bool, int, str):
        return e
    (tag, x), = e.items()
    if tag == "f":
        return float.fromhex(x)
    if tag == "T":
        return tuple(_dec(y) for y in x)
    if tag == "L":
        return [_dec(y) for y in x]
    if tag == "D":
        return {_dec(k): _dec(y) for k, y in x}
    if tag == "c":
        return complex(float.fromhex(x[0]), float.fromhex(x[1]))
    if tag == "M":
        return _missing()
    if tag == "dt":
        return np.dtype(x)
    if tag == "ty":
        return _BUILTIN_BY_NAME.get(x) or _resolve(x)
    if tag == "fn":
        return _resolve(x)
    if tag == "pt":
        return jax.tree_util.tree_unflatten(_dec_tree(x[0]), [_dec(y) for y in x[1]])
    raise ValueError(f"unknown tag {tag}")


def _enc_tree(td) -> object:
    nd = td.node_data()
    if nd is None:
        return "*"
    typ, aux = nd
    return [_type_name(typ), _enc(aux), [_enc_tree(c) for c in td.children()]]


def _dec_tree(e):
    reg = jax.tree_util.default_registry
    if e == "*":
        return jax.tree_util.tree_structure(0)
    name, aux, kids = e
    typ = _BUILTIN_BY_NAME[name] if name in _BUILTIN_BY_NAME else _resolve(name)
    return jax.tree_util.PyTreeDef.from_node_data_and_children(reg, (typ, _dec(aux)), [_dec_tree(k) for k in kids])


def _aval(x) -> tuple:
    return tuple(np.shape(x)), np.dtype(x.dtype).str, bool(getattr(x, "weak_type", False))


# -- the wrapper --------------------------------------------------------------------------------


class jit:
    """`eqx.filter_jit(fun)` whose traced programs are kept on disk (module docstring).

    `fun` must be a module-level hbmjax function whose trace depends only on its arguments and
    hbmjax's source. Arrays (`eqx.is_array`) are traced, every other leaf is static, as in
    `eqx.filter_jit`; results are the same pytrees."""

    def __init__(self, fun):
        if getattr(fun, "__closure__", None) is not None or not _own(fun):
            raise TypeError(f"{fun!r}: only module-level hbmjax functions can be stored")
        self.fun = fun
        self.plain = eqx.filter_jit(fun)
        self.name = f"{fun.__module__}:{fun.__qualname__}"
        self._keys: dict = {}
        self._programs: dict = {}  # key -> (jitted exported call, out treedef, out leaves: values, _ARRAY where traced)
        functools.update_wrapper(self, fun)

    def __get__(self, obj, objtype=None):  # never a method: a plain function attribute
        return self

    def __call__(self, *args, **kwargs):
        d = store_dir()
        if d is None:
            return self.plain(*args, **kwargs)
        leaves, treedef = jax.tree_util.tree_flatten((args, kwargs))
        mask = [eqx.is_array(x) for x in leaves]
        dyn = [x for x, m in zip(leaves, mask) if m]
        if any(isinstance(x, jax.core.Tracer) for x in dyn) or jax.device_count() > 1:
            return self.plain(*args, **kwargs)
        key = self._key(treedef, leaves, mask)
        if key is None:
            return self.plain(*args, **kwargs)
        prog = self._programs.get(key) or self._load(d, key) or self._export(d, key, treedef, leaves, mask, dyn)
        if prog is None:
            return self.plain(*args, **kwargs)
        call, out_tree, out_static = prog
        it = iter(call(*dyn))
        return jax.tree_util.tree_unflatten(out_tree, [next(it) if s is _ARRAY else s for s in out_static])

    def _key(self, treedef, leaves, mask):
        sig = tuple(_aval(x) if m else x for x, m in zip(leaves, mask))  # static values; avals of the arrays
        try:
            memo = (treedef, sig)
            hash(memo)
        except TypeError:
            memo = None
        if memo is not None and memo in self._keys:
            return self._keys[memo]
        try:
            desc = [self.name, _source_hash(), _environment(), _enc_tree(treedef),
                    [a if m else _enc(a) for a, m in zip(sig, mask)]]
            key = hashlib.sha256(json.dumps(desc, sort_keys=True).encode()).hexdigest()
        except _Uncacheable as e:
            _log.debug("not keyed: %s: %s", self.name, e)
            key = None
        if memo is not None:
            self._keys[memo] = key
        return key

    def _load(self, d, key):
        path = os.path.join(d, key + _SUFFIX)
        try:
            with open(path, "rb") as f:
                blob = f.read()
        except OSError:
            return None
        try:
            if blob[:8] != _MAGIC:
                raise ValueError("not a stored program")
            n = int.from_bytes(blob[8:16], "little")
            meta = json.loads(blob[16:16 + n])
            exported = jax.export.deserialize(bytearray(blob[16 + n:]))
            out_tree, out_static = _dec_tree(meta["tree"]), [_ARRAY if s == {"A": 1} else _dec(s) for s in meta["leaves"]]
        except Exception:  # noqa: BLE001  a damaged or foreign file: trace again and rewrite it
            return None
        prog = (_jit_call(exported), out_tree, out_static)
        self._programs[key] = prog
        return prog

    def _export(self, d, key, treedef, leaves, mask, dyn):
        record = {}

        def flat(*arrays):
            it = iter(arrays)
            args, kwargs = jax.tree_util.tree_unflatten(treedef, [next(it) if m else x for x, m in zip(leaves, mask)])
            out = self.fun(*args, **kwargs)
            out_leaves, out_tree = jax.tree_util.tree_flatten(out)
            record["tree"] = out_tree
            record["leaves"] = [_ARRAY if eqx.is_array(x) else x for x in out_leaves]
            return [x for x in out_leaves if eqx.is_array(x)]

        try:
            exported = jax.export.export(jax.jit(flat))(*dyn)
            meta = json.dumps(dict(tree=_enc_tree(record["tree"]),
                                   leaves=[{"A": 1} if x is _ARRAY else _enc(x) for x in record["leaves"]])).encode()
            blob = _MAGIC + len(meta).to_bytes(8, "little") + meta + exported.serialize()
        except Exception as e:  # noqa: BLE001  not exportable (or the function raised): trace as eqx.filter_jit does
            _log.debug("not stored: %s: %s: %s", self.name, type(e).__name__, e)
            self._keys = {k: (None if v == key else v) for k, v in self._keys.items()}
            return None
        _log.debug("stored: %s as %s", self.name, key)
        _write(d, key + _SUFFIX, blob)
        prog = (_jit_call(exported), record["tree"], record["leaves"])
        self._programs[key] = prog
        return prog


def _jit_call(exported):
    """The exported program, jitted with every input placed on the default device. A stored
    program's outputs are committed to their device and arrays made from NumPy are not, and jit
    compiles once for each mix of the two: the fold locator, fed its own results as guesses,
    compiled its program twice (0.59 s of a cold `hbmjax sweep`)."""
    d = jax.config.jax_default_device
    dev = jax.devices()[0] if d is None else jax.devices(d)[0] if isinstance(d, str) else d
    return jax.jit(exported.call, in_shardings=jax.sharding.SingleDeviceSharding(dev))


def _write(d: str, name: str, blob: bytes) -> None:
    """Write d/name whole or not at all (`_io`'s temporary file + rename); a folder that cannot be
    written leaves the store empty."""
    from ._io import _atomic_write_bytes

    try:
        os.makedirs(d, exist_ok=True)
        prune(d)
        _atomic_write_bytes(os.path.join(d, name), blob)
    except OSError:
        pass


def prune(d: str, max_bytes: int = MAX_BYTES, *, every_s: float = PRUNE_EVERY_S) -> int:
    """Delete the least recently used stored programs in `d` until they take at most
    `max_bytes` (and temporary files older than `every_s`, left by a process killed while
    writing); at most once per `every_s` seconds per folder. Returns the number deleted."""
    import time

    from ._cache import _remove, due, least_recent

    if not due(d, every_s):
        return 0
    try:
        files, stale, total = [], [], 0
        with os.scandir(d) as it:
            for e in it:
                if e.name.endswith(_SUFFIX):
                    st = e.stat()
                    files.append((max(st.st_atime, st.st_mtime), st.st_size, e.path))
                    total += st.st_size
                elif e.name.endswith(".tmp") and time.time() - e.stat().st_mtime > every_s:
                    stale.append(e.path)  # left by a process killed while writing
    except OSError:
        return 0
    gone = stale + [path for _, _, path in least_recent(files, total, max_bytes)]
    for path in gone:
        _remove(path)
    return len(gone)
