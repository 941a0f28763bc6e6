"""Files that cannot be corrupted: atomic writes, folder locks, checksums and pickle-free state.

* :func:`atomic_save`, :func:`atomic_write`, :func:`atomic_json`: a reader (or a run killed
  mid-write) sees the old file or the new one, never a part. The temporary file is
  ``.<name>.<host>.<pid>.<token>.tmp`` in the same folder, created with mode ``0o666`` less the
  umask (like any ``open()``), fsynced and renamed. :func:`remove_temp_files` removes the temporary
  files of this process, or those of processes that are gone.
* :func:`strict_json`: JSON with ``null`` for NaN and infinities (``json.dumps`` would write a bare
  ``NaN``, which is not JSON).
* :class:`FolderLock`: an exclusive lock on a folder (``filelock``: ``flock`` on a lock file,
  or its soft lock with stale-lock detection where ``flock`` is not supported), whose lock file
  names the holder's pid, host, start time and command. A second writer gets
  :class:`LockedError`, which says who holds the lock.
* :func:`sha256_file`: the checksum that checkpoint manifests list.
* :func:`check_writable_folder`: a folder to write into (or to create) is checked before any
  work starts, so that a read-only mount or a file in its place fails at once, with its reason;
  :func:`os_error_text` says what an ``OSError`` met (a full disk, say) in one line.
* :func:`refuse_links`: a folder that holds a symbolic link is refused (a file written or
  appended through a link planted in a run folder, say one received as an archive, would land
  outside it). The lock files are opened with ``O_NOFOLLOW`` as well.
* :func:`save_state` / :func:`load_state`: an object graph (numbers, strings, arrays, lists, dicts,
  numpy generators and seed sequences, and instances of an explicit list of classes) as one
  ``.npz`` file: the arrays as ``.npy`` members, the rest as JSON. Loading never unpickles and never
  runs code from the file: it rebuilds only the classes the caller allows, by setting their
  attributes (frozen dataclasses and named tuples go through their constructor, so their
  validation runs).

Used by the Q-table files, datasets, sweep markers and training checkpoints.
"""

from __future__ import annotations

import collections
import dataclasses
import enum
import errno
import hashlib
import io
import json
import math
import os
import re
import secrets
import socket
import sys
import time
from collections.abc import Callable, Iterable
from typing import Any, BinaryIO

import numpy as np

__all__ = [
    "FolderLock",
    "LockedError",
    "atomic_json",
    "atomic_save",
    "atomic_write",
    "check_writable_folder",
    "load_state",
    "os_error_text",
    "refuse_links",
    "remove_temp_files",
    "save_state",
    "sha256_file",
    "strict_json",
]

_HOST = re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname() or "host")[:64] or "host"
_TEMP = re.compile(r"^\.(?P<name>.+)\.(?P<host>[A-Za-z0-9-]+)\.(?P<pid>\d+)\.(?P<tok>[0-9a-f]{8})\.tmp$")
_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
# temporary files of versions before this one: ".<name>.<mkstemp token>.tmp"
_LEGACY_TEMP = re.compile(r"^\..+\.tmp$")


def _fsync_dir(path: str) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory fds
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def _temp_path(path: str) -> str:
    d, base = os.path.split(os.path.abspath(path))
    return os.path.join(d, f".{base}.{_HOST}.{os.getpid()}.{secrets.token_hex(4)}.tmp")


def atomic_save(path: str, save: Callable[[str], None]) -> None:
    """Atomic ``path`` for savers that want a file name (``model.save``): ``save(tmp)`` writes a
    temporary file in the same folder, which is fsynced and renamed onto ``path``. The file gets
    the mode a plain ``open(path, "w")`` would give (``0o666`` less the umask)."""
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    tmp = _temp_path(path)
    os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
    try:
        save(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
        _fsync_dir(d)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write(path: str, write: Callable[[BinaryIO], Any]) -> None:
    """Write ``path`` atomically: ``write(f)`` into a temporary file in the same folder, fsync,
    ``os.replace`` (a reader sees the old file or the new one, never a part)."""

    def save(tmp: str) -> None:
        with open(tmp, "wb") as f:
            write(f)

    atomic_save(path, save)


def _json_safe(obj: Any) -> Any:
    """``obj`` with NaN/inf floats replaced by ``None`` and numpy values made plain."""
    if isinstance(obj, bool | np.bool_):
        return bool(obj)
    if isinstance(obj, float | np.floating):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, dict):
        return {str(k) if not isinstance(k, str) else k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _json_safe(obj.tolist())
    return obj


def strict_json(obj: Any, indent: int | None = 1, default: Callable[[Any], Any] | None = None) -> str:
    """``json.dumps`` that writes ``null`` for NaN and +-inf (valid JSON, RFC 8259)."""
    if default is not None:
        obj = json.loads(json.dumps(obj, default=default))
    return json.dumps(_json_safe(obj), indent=indent, allow_nan=False)


def atomic_json(path: str, obj: Any) -> None:
    """``obj`` as strict JSON (NaN and inf as ``null``) to ``path`` atomically."""
    data = strict_json(obj).encode()
    atomic_write(path, lambda f: f.write(data))


def _pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # pragma: no cover - another user's process
        return True
    except OSError:  # pragma: no cover
        return False
    return True


def remove_temp_files(folder: str, own_only: bool = True, name: str | None = None) -> list[str]:
    """Remove the temporary files of :func:`atomic_save` in ``folder``; returns their names.

    ``own_only=True``: only this process's. ``own_only=False``: also those of processes on this
    host that are no longer running, and (the caller holds the folder's lock) those of older
    versions (no pid in the name). ``name``: only the temporary files of the file ``name`` in
    ``folder``, and none of older versions (a folder that is not locked: a dataset's, say). A
    live process's temporary file is never removed."""
    removed: list[str] = []
    try:
        names = os.listdir(folder)
    except FileNotFoundError:
        return removed
    me = os.getpid()
    for f in names:
        m = _TEMP.match(f)
        if m:
            pid, host = int(m["pid"]), m["host"]
            mine = host == _HOST and pid == me
            stale = host == _HOST and pid != me and not _pid_alive(pid)
            if not (mine or (not own_only and stale)) or (name is not None and m["name"] != name):
                continue
        elif own_only or name is not None or not _LEGACY_TEMP.match(f):
            continue
        try:
            os.unlink(os.path.join(folder, f))
            removed.append(f)
        except FileNotFoundError:  # pragma: no cover - removed meanwhile
            pass
    return removed


def check_writable_folder(path: str, what: str, file: bool = False) -> None:
    """``ValueError`` naming ``what`` (an argument, ``--runs-dir``) and ``path`` unless this
    process can create files in the folder ``path``, or create ``path`` itself (``file=True``:
    ``path`` is a file to write, and this is checked for its folder): the nearest existing
    ancestor must be a folder, writable (not on a read-only file system, with write permission).
    Checks only: nothing is created, so a caller can check before it computes."""
    p = os.path.abspath(path)
    probe = os.path.dirname(p) if file else p
    while not os.path.lexists(probe) and os.path.dirname(probe) != probe:
        probe = os.path.dirname(probe)
    if not os.path.isdir(probe):
        where = "" if probe == p else f"{probe} "
        raise ValueError(f"{what} {path}: {where}is a file, not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        try:
            ro = bool(os.statvfs(probe).f_flag & os.ST_RDONLY)
        except (OSError, AttributeError):  # pragma: no cover - no statvfs
            ro = False
        why = "read-only file system" if ro else "no write permission"
        raise ValueError(f"{what} {path}: cannot create files in {probe} ({why})")


def os_error_text(err: OSError, where: str | None = None) -> str:
    """One line for an ``OSError``: the file (or ``where``, when the error names none), the
    system's message and the errno's name: ``/runs/r/checkpoints: No space left on device
    (ENOSPC)``."""
    name = errno.errorcode.get(err.errno, "") if isinstance(err.errno, int) else ""
    msg = err.strerror or str(err)
    files = [str(f) for f in (err.filename, err.filename2) if f is not None]
    at = " -> ".join(files) if files else where
    return (f"{at}: " if at else "") + msg + (f" ({name})" if name else "")


def sha256_file(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# ---------------------------------------------------------------------------------------------
# folder locks


def find_link(folder: str) -> str | None:
    """The first symbolic link that is ``folder`` or lies under it (none is followed), or None."""
    if os.path.islink(folder):
        return folder
    for dirpath, dirnames, filenames in os.walk(folder, followlinks=False):
        for name in sorted(dirnames + filenames):
            p = os.path.join(dirpath, name)
            if os.path.islink(p):
                return p
    return None


def refuse_links(folder: str, what: str = "folder") -> None:
    """``ValueError`` naming the link when ``folder`` is, or holds, a symbolic link.

    The files of a run folder that are not written atomically (the lock, the monitor CSV that a
    resumed run truncates and appends to, TensorBoard's event files) would be written through a
    link, to wherever it points; an atomic write into a linked sub-folder would too. A folder
    with links is therefore refused as a whole, before anything is opened for writing.
    """
    link = find_link(folder)
    if link is not None:
        try:
            target = os.readlink(link)
        except OSError:
            target = "?"
        raise ValueError(
            f"{what} {folder}: {link} is a symbolic link (to {target}); writes through it would land "
            f"outside the {what}. Replace it with the file it points to, or remove it"
        )


class LockedError(ValueError):
    """Another process holds the lock (the message says which)."""


def _describe(info: dict[str, Any] | None, path: str) -> str:
    if not info:
        return f"a process that left no details in {path}"
    who = f"pid {info.get('pid')} on {info.get('host')}"
    if info.get("child_pid"):
        who += f" (and its child pid {info['child_pid']})"
    since = info.get("started")
    cmd = info.get("command")
    return who + (f" since {since}" if since else "") + (f": {cmd}" if cmd else "")


class FolderLock:
    """An exclusive lock on ``folder`` through the file ``folder/name``.

    The locking is :class:`filelock.FileLock` (``flock``: released by the kernel when the
    holder dies, so a lock is never stale; a child process given the descriptor :attr:`fd`
    keeps it held) or, where the filesystem has no ``flock``, :class:`filelock.SoftFileLock`
    on ``folder/name.excl`` (an ``O_EXCL`` marker, which filelock takes over when it names a
    process of this host that is gone). What this class adds is the holder's details: the lock
    file holds ``{"pid", "host", "started", "command", "what"}`` (and what :meth:`update`
    adds), and ``acquire`` raises :class:`LockedError` quoting them. ``wait`` seconds > 0
    retries until then.
    """

    def __init__(self, folder: str, name: str = ".lock", what: str = "folder") -> None:
        self.folder = folder
        self.path = os.path.join(folder, name)
        self.what = what
        self.fd: int | None = None  # the lock file's descriptor while the lock is held
        self.info: dict[str, Any] = {}
        self._soft = False  # no flock on this filesystem: filelock's soft lock on name.excl
        self._lock: Any = None  # the held filelock lock

    def _read(self) -> dict[str, Any] | None:
        try:
            with open(self.path, encoding="utf-8") as f:
                info = json.loads(f.read() or "null")
        except (OSError, ValueError):
            return None
        return info if isinstance(info, dict) else None

    def _message(self) -> str:
        return (
            f"{self.what} {self.folder} is locked by {_describe(self._read(), self.path)}. "
            "Another process is writing it: wait for it to end or stop it"
        )

    def _write_info(self, **extra: Any) -> None:
        assert self.fd is not None
        self.info = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": time.strftime("%Y-%m-%d %H:%M:%S"),
            "command": " ".join(sys.argv),
            "what": self.what,
            **self.info,
            **extra,
        }
        data = json.dumps(self.info).encode()
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, data, 0)
        os.fsync(self.fd)

    def _on_acquired(self, fd: int) -> None:
        # filelock lends the locked descriptor here, once per acquisition: the holder's details go in
        self.fd = fd
        self._write_info()

    def update(self, **extra: Any) -> None:
        """Add fields to the lock file (e.g. ``child_pid``)."""
        self._write_info(**extra)

    def _link_error(self) -> ValueError:
        return ValueError(f"{self.path} is a symbolic link; refusing to lock {self.what} through it")

    def _acquire(self, wait: float) -> None:
        import filelock

        if not self._soft:
            native = filelock.FileLock(
                self.path,
                timeout=wait,
                thread_local=False,
                fallback_to_soft=False,  # this class falls back itself, keeping the holder's details
                on_acquired=self._on_acquired,
            )
            try:
                native.acquire(poll_interval=0.2)
            except OSError as e:  # filelock.Timeout is no OSError
                if e.errno == errno.ELOOP:
                    raise self._link_error() from None
                if e.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
                    raise
                self._soft = True  # no flock here
            else:
                self._lock = native
                return
        # at least two tries: filelock before 4 breaks a dead holder's marker on one try and takes
        # the lock on the next
        soft = filelock.SoftFileLock(self.path + ".excl", timeout=max(wait, 0.3), thread_local=False)
        soft.acquire(poll_interval=0.2)
        try:
            self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT | _NOFOLLOW, 0o666)
            self._write_info()
        except BaseException as e:
            if self.fd is not None:
                os.close(self.fd)
                self.fd = None
            soft.release()
            if isinstance(e, OSError) and e.errno == errno.ELOOP:
                raise self._link_error() from None
            raise
        self._lock = soft

    def acquire(self, wait: float = 0.0) -> FolderLock:
        import filelock

        os.makedirs(self.folder, exist_ok=True)
        if os.path.islink(self.path):
            raise self._link_error()
        try:
            self._acquire(max(0.0, wait))
        except filelock.Timeout:
            raise LockedError(self._message()) from None
        return self

    def release(self) -> None:
        if self._lock is None:
            return
        if self.fd is not None:
            try:
                os.ftruncate(self.fd, 0)  # a free lock names no holder
            except OSError:  # pragma: no cover
                pass
            if self._soft:
                os.close(self.fd)  # (the native descriptor is filelock's: it closes it)
            self.fd = None
        lock, self._lock = self._lock, None
        lock.release()

    def __enter__(self) -> FolderLock:
        return self.acquire()

    def __exit__(self, *exc: Any) -> None:
        self.release()


# ---------------------------------------------------------------------------------------------
# pickle-free state files

STATE_FORMAT = "mas-rukf-state"
STATE_VERSION = 1
_BIT_GENERATORS: dict[str, type] = {
    c.__name__: c
    for c in (np.random.PCG64, np.random.PCG64DXSM, np.random.MT19937, np.random.Philox, np.random.SFC64)
}


def class_path(cls: type) -> str:
    return f"{cls.__module__}:{cls.__qualname__}"


def _custom(cls: type, name: str) -> bool:
    return getattr(cls, name, None) is not getattr(object, name, None)


class _Encoder:
    def __init__(self, allowed: dict[str, type]) -> None:
        self.allowed = allowed
        self.arrays: dict[str, np.ndarray] = {}
        self.memo: dict[int, tuple[int, Any]] = {}

    def _ref(self, obj: Any) -> tuple[int, dict[str, Any] | None]:
        """(id, None) for a new object (memoised now), (id, {"$ref": id}) for one seen before."""
        k = id(obj)
        if k in self.memo:
            return self.memo[k][0], {"$ref": self.memo[k][0]}
        n = len(self.memo)
        self.memo[k] = (n, obj)  # keeps obj alive, so that its id is not reused
        return n, None

    def array(self, a: np.ndarray, where: str) -> str:
        if a.dtype.hasobject or a.dtype.fields is not None:
            raise ValueError(f"{where}: arrays of dtype {a.dtype} cannot be stored without pickle")
        key = f"a{len(self.arrays)}"
        self.arrays[key] = a
        return key

    def enc(self, obj: Any, where: str) -> Any:
        if obj is None or isinstance(obj, bool | str):
            return obj
        if type(obj) is int:
            return obj
        if type(obj) is float:
            return obj if math.isfinite(obj) else {"$f": repr(obj)}
        if isinstance(obj, np.generic):
            return {"$np": self.array(np.asarray(obj), where)}
        if isinstance(obj, np.ndarray):
            n, ref = self._ref(obj)
            return ref or {"$nd": self.array(obj, where), "id": n}
        if isinstance(obj, np.dtype):
            return {"$dtype": obj.str}
        if isinstance(obj, type) and issubclass(obj, np.generic):
            return {"$type": np.dtype(obj).str}
        if type(obj) is tuple:
            return {"$tuple": [self.enc(v, f"{where}[{i}]") for i, v in enumerate(obj)]}
        if type(obj) is bytes:
            return {"$bytes": self.array(np.frombuffer(obj, dtype=np.uint8).copy(), where)}
        if type(obj) is list:
            n, ref = self._ref(obj)
            return ref or {"$list": [self.enc(v, f"{where}[{i}]") for i, v in enumerate(obj)], "id": n}
        if type(obj) is collections.deque:
            return {"$deque": [self.enc(v, f"{where}[{i}]") for i, v in enumerate(obj)], "maxlen": obj.maxlen}
        if type(obj) in (dict, collections.OrderedDict):
            n, ref = self._ref(obj)
            items = [[self.enc(k, f"{where} key"), self.enc(v, f"{where}[{k!r}]")] for k, v in obj.items()]
            tag = "$dict" if type(obj) is dict else "$odict"
            return ref or {tag: items, "id": n}
        if isinstance(obj, np.random.SeedSequence):
            n, ref = self._ref(obj)
            return ref or {
                "$seedseq": {
                    "entropy": self.enc(obj.entropy, where),
                    "spawn_key": list(obj.spawn_key),
                    "pool_size": int(obj.pool_size),
                    "n_children_spawned": int(obj.n_children_spawned),
                },
                "id": n,
            }
        if isinstance(obj, np.random.BitGenerator):
            name = type(obj).__name__
            if _BIT_GENERATORS.get(name) is not type(obj):
                raise ValueError(f"{where}: bit generator {type(obj)!r} is not supported")
            n, ref = self._ref(obj)
            seq = getattr(obj, "seed_seq", None)
            return ref or {
                "$bitgen": name,
                "state": self.enc(obj.state, f"{where}.state"),
                "seed_seq": self.enc(seq, f"{where}.seed_seq")
                if isinstance(seq, np.random.SeedSequence)
                else None,
                "id": n,
            }
        if isinstance(obj, np.random.Generator):
            n, ref = self._ref(obj)
            return ref or {"$gen": self.enc(obj.bit_generator, f"{where}.bit_generator"), "id": n}
        cls = type(obj)
        path = class_path(cls)
        if self.allowed.get(path) is not cls:
            raise ValueError(f"{where}: an object of class {path} is not in the list of storable classes")
        if isinstance(obj, enum.Enum):
            return {"$enum": path, "value": self.enc(obj.value, where)}
        n, ref = self._ref(obj)
        if ref:
            return ref
        if isinstance(obj, tuple) and hasattr(cls, "_fields"):  # a NamedTuple (SimState)
            fields = {name: self.enc(v, f"{where}.{name}") for name, v in zip(cls._fields, obj, strict=True)}
            return {"$ntuple": path, "fields": fields, "id": n}
        if dataclasses.is_dataclass(obj) and cls.__dataclass_params__.frozen:  # type: ignore[attr-defined]
            fields = {
                f.name: self.enc(getattr(obj, f.name), f"{where}.{f.name}") for f in dataclasses.fields(obj)
            }
            return {"$frozen": path, "fields": fields, "id": n}
        state = obj.__getstate__() if _custom(cls, "__getstate__") else obj.__dict__
        if not isinstance(state, dict) or getattr(cls, "__slots__", ()) not in ((), None):
            raise ValueError(f"{where}: {path} has a state that is not an attribute dict")
        attrs = {str(k): self.enc(v, f"{where}.{k}") for k, v in state.items()}
        return {"$obj": path, "attrs": attrs, "id": n}


class _Decoder:
    def __init__(self, arrays: dict[str, np.ndarray], allowed: dict[str, type], where: str) -> None:
        self.arrays = arrays
        self.allowed = allowed
        self.where = where
        self.memo: dict[int, Any] = {}

    def fail(self, at: str, msg: str) -> ValueError:
        return ValueError(f"{self.where}: {at}: {msg}")

    def array(self, key: Any, at: str) -> np.ndarray:
        if not isinstance(key, str) or key not in self.arrays:
            raise self.fail(at, f"refers to a missing array {key!r}")
        return self.arrays[key]

    def keep(self, node: dict[str, Any], obj: Any, at: str) -> Any:
        n = node.get("id")
        if not isinstance(n, int) or isinstance(n, bool) or n in self.memo:
            raise self.fail(at, f"bad or repeated object id {n!r}")
        self.memo[n] = obj
        return obj

    def cls(self, path: Any, at: str) -> type:
        if not isinstance(path, str) or path not in self.allowed:
            raise self.fail(at, f"class {path!r} is not one this file may hold; nothing was loaded")
        return self.allowed[path]

    def dec(self, node: Any, at: str) -> Any:
        if node is None or isinstance(node, bool | str | int | float):
            return node
        if isinstance(node, list):
            raise self.fail(at, "a bare JSON list (expected a tagged node)")
        if not isinstance(node, dict):
            raise self.fail(at, f"unexpected JSON value {node!r}")
        if "$ref" in node:
            if node["$ref"] not in self.memo:
                raise self.fail(at, f"refers to an unknown object {node['$ref']!r}")
            return self.memo[node["$ref"]]
        if "$f" in node:
            if node["$f"] not in ("nan", "inf", "-inf"):
                raise self.fail(at, f"bad float {node['$f']!r}")
            return float(node["$f"])
        if "$np" in node:
            a = self.array(node["$np"], at)
            if a.ndim != 0:
                raise self.fail(at, "a numpy scalar must be a 0-d array")
            return a[()]
        if "$nd" in node:
            return self.keep(node, self.array(node["$nd"], at), at)
        if "$bytes" in node:
            return self.array(node["$bytes"], at).tobytes()
        if "$dtype" in node or "$type" in node:
            s = node.get("$dtype", node.get("$type"))
            if not isinstance(s, str) or not re.fullmatch(r"[<>|=]?[biufcUSmM]\d*(\[\w+\])?", s):
                raise self.fail(at, f"bad dtype {s!r}")
            dt = np.dtype(s)
            return dt if "$dtype" in node else dt.type
        if "$tuple" in node:
            return tuple(self.dec(v, f"{at}[{i}]") for i, v in enumerate(self._items(node["$tuple"], at)))
        if "$list" in node:
            out: list[Any] = self.keep(node, [], at)
            out.extend(self.dec(v, f"{at}[{i}]") for i, v in enumerate(self._items(node["$list"], at)))
            return out
        if "$deque" in node:
            maxlen = node.get("maxlen")
            if maxlen is not None and (not isinstance(maxlen, int) or maxlen < 0):
                raise self.fail(at, f"bad deque maxlen {maxlen!r}")
            return collections.deque(
                (self.dec(v, f"{at}[{i}]") for i, v in enumerate(self._items(node["$deque"], at))), maxlen
            )
        if "$dict" in node or "$odict" in node:
            d: dict[Any, Any] = self.keep(node, {} if "$dict" in node else collections.OrderedDict(), at)
            for i, kv in enumerate(self._items(node.get("$dict", node.get("$odict")), at)):
                if not isinstance(kv, list) or len(kv) != 2:
                    raise self.fail(at, f"dict item {i} is not a [key, value] pair")
                k = self.dec(kv[0], f"{at} key {i}")
                try:
                    hash(k)
                except TypeError:
                    raise self.fail(at, f"dict key {k!r} is not hashable") from None
                d[k] = self.dec(kv[1], f"{at}[{k!r}]")
            return d
        if "$seedseq" in node:
            s = node["$seedseq"]
            if not isinstance(s, dict):
                raise self.fail(at, "bad seed sequence")
            try:
                seq = np.random.SeedSequence(
                    self.dec(s.get("entropy"), at),
                    spawn_key=tuple(s.get("spawn_key", ())),
                    pool_size=s.get("pool_size", 4),
                    n_children_spawned=s.get("n_children_spawned", 0),
                )
            except (TypeError, ValueError, OverflowError) as e:
                raise self.fail(at, f"bad seed sequence ({e})") from None
            return self.keep(node, seq, at)
        if "$bitgen" in node:
            cls = _BIT_GENERATORS.get(node["$bitgen"]) if isinstance(node["$bitgen"], str) else None
            if cls is None:
                raise self.fail(at, f"unknown bit generator {node['$bitgen']!r}")
            seq = self.dec(node.get("seed_seq"), f"{at}.seed_seq")
            if seq is not None and not isinstance(seq, np.random.SeedSequence):
                raise self.fail(at, "seed_seq is not a seed sequence")
            bg = cls(seq) if seq is not None else cls()
            try:
                bg.state = self.dec(node.get("state"), f"{at}.state")
            except (TypeError, ValueError, KeyError, OverflowError) as e:
                raise self.fail(at, f"bad bit generator state ({e})") from None
            return self.keep(node, bg, at)
        if "$gen" in node:
            bg = self.dec(node["$gen"], f"{at}.bit_generator")
            if not isinstance(bg, np.random.BitGenerator):
                raise self.fail(at, "a generator needs a bit generator")
            return self.keep(node, np.random.Generator(bg), at)
        if "$enum" in node:
            cls = self.cls(node["$enum"], at)
            try:
                return cls(self.dec(node.get("value"), at))
            except ValueError:
                raise self.fail(at, f"{node.get('value')!r} is not a {cls.__name__}") from None
        if "$ntuple" in node:
            cls = self.cls(node["$ntuple"], at)
            fields = node.get("fields")
            if not isinstance(fields, dict) or not (issubclass(cls, tuple) and hasattr(cls, "_fields")):
                raise self.fail(at, "bad named-tuple node")
            if set(fields) != set(cls._fields):
                raise self.fail(
                    at, f"{cls.__name__} fields {sorted(fields)} differ from {sorted(cls._fields)}"
                )
            record = cls(**{k: self.dec(v, f"{at}.{k}") for k, v in fields.items()})
            return self.keep(node, record, at)
        if "$frozen" in node:
            cls = self.cls(node["$frozen"], at)
            fields = node.get("fields")
            if not isinstance(fields, dict) or not dataclasses.is_dataclass(cls):
                raise self.fail(at, "bad dataclass node")
            names = {f.name for f in dataclasses.fields(cls) if f.init}
            if set(fields) != names:
                raise self.fail(at, f"{cls.__name__} fields {sorted(fields)} differ from {sorted(names)}")
            kw = {k: self.dec(v, f"{at}.{k}") for k, v in fields.items()}
            try:
                obj = cls(**kw)  # the constructor validates the values
            except (TypeError, ValueError) as e:
                raise self.fail(at, f"invalid {cls.__name__} ({e})") from None
            return self.keep(node, obj, at)
        if "$obj" in node:
            cls = self.cls(node["$obj"], at)
            attrs = node.get("attrs")
            if not isinstance(attrs, dict):
                raise self.fail(at, "bad object node")
            obj = self.keep(node, object.__new__(cls), at)
            state = {k: self.dec(v, f"{at}.{k}") for k, v in attrs.items()}
            if _custom(cls, "__setstate__"):
                obj.__setstate__(state)
            else:
                obj.__dict__.update(state)
            return obj
        raise self.fail(at, f"unknown node {sorted(node)[:3]}")

    def _items(self, v: Any, at: str) -> list[Any]:
        if not isinstance(v, list):
            raise self.fail(at, "expected a JSON list")
        return v


def _allowed_map(classes: Iterable[type]) -> dict[str, type]:
    return {class_path(c): c for c in classes}


def save_state(path: str, obj: Any, classes: Iterable[type] = (), kind: str = "state") -> None:
    """Write ``obj`` to ``path`` (``.npz``, no pickle) atomically; objects of ``classes`` may
    appear in it (by their attributes), anything else raises ``ValueError`` naming where."""
    enc = _Encoder(_allowed_map(classes))
    tree = enc.enc(obj, kind)
    header = {"format": STATE_FORMAT, "version": STATE_VERSION, "kind": kind}
    text = json.dumps({"header": header, "root": tree}, allow_nan=False).encode()
    arrays = {"__json__": np.frombuffer(text, dtype=np.uint8), **enc.arrays}

    def write(f: BinaryIO) -> None:
        np.savez(f, **arrays)  # type: ignore[arg-type]

    atomic_write(path, write)


def load_state(path: str, classes: Iterable[type] = (), kind: str = "state") -> Any:
    """Read a :func:`save_state` file. ``ValueError`` naming ``path`` if it is not one, holds a
    class outside ``classes`` or is damaged. Never unpickles."""
    try:
        with open(path, "rb") as f:
            raw = f.read()
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file") from None
    except Exception as e:
        raise ValueError(f"{path}: not a readable state file ({type(e).__name__}: {e})") from None
    blob = arrays.pop("__json__", None)
    if blob is None or blob.dtype != np.uint8 or blob.ndim != 1:
        raise ValueError(f"{path}: not a mas-rukf state file (no __json__ member)")
    try:
        doc = json.loads(blob.tobytes().decode())
    except (UnicodeDecodeError, ValueError, RecursionError) as e:
        raise ValueError(f"{path}: the state's JSON is damaged ({type(e).__name__}: {e})") from None
    header = doc.get("header") if isinstance(doc, dict) else None
    if not isinstance(header, dict) or header.get("format") != STATE_FORMAT:
        raise ValueError(f"{path}: not a mas-rukf state file (header {header!r})")
    if header.get("version") != STATE_VERSION:
        raise ValueError(f"{path}: state format version {header.get('version')!r}, expected {STATE_VERSION}")
    if header.get("kind") != kind:
        raise ValueError(f"{path}: holds a {header.get('kind')!r} state, expected {kind!r}")
    try:
        return _Decoder(arrays, _allowed_map(classes), path).dec(doc.get("root"), kind)
    except RecursionError:
        raise ValueError(f"{path}: the state is nested too deeply") from None
