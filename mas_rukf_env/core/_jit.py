"""``njit`` for every compiled function of :mod:`mas_rukf_env.core`, and where their machine code is cached.

numba's own ``cache=True`` writes a function's machine code next to its source file
(``__pycache__``) or, failing that, under ``~/.cache/numba``, and stamps it with that one source
file. For this package that fails three ways:

* a read-only install run by a user without a writable home raises at import
  (``RuntimeError: cannot cache function 'wrap_angle': no locator available``);
* a cache filled inside the package by one user is not used by another, who compiles again;
* the fused kernel spans several files (``kernel.py`` and its stage modules, ``episode.py``, ``rewards.py``): a
  function of ``episode.py`` compiles in the helpers of ``kernel.py`` it calls, so after an edit
  of such a helper numba would load the stale machine code (its stamp, ``episode.py``, did not
  change).

So every cached function of the core goes, through :func:`njit`, into one directory per
environment::

    <root>/<version>-<env key>/

``env key`` (:func:`env_key`) hashes the package version, numba's, numpy's and Python's versions
and the platform. In it every function has its own key (:func:`function_key`): its compile
options, its own bytecode and, recursively, what it names (the keys of the compiled functions it
calls, the constants it reads, the classes of the package it uses). The key stamps the
function's index and names its files, so an edit of one stage recompiles that stage and the
functions that call it, and loads the rest; a function moved down a file by an edit above it
keeps its key. (Until 2026-12-25 one key hashed the bytes of every core file: any edit of any
stage recompiled everything. The fused kernels call almost every stage, so an edit of a stage
still recompiles them: ``docs/performance.md``, "Compile time".) A copy of the same sources
elsewhere (another install, a container image) computes the same keys.
``<root>`` is the first usable of (:func:`candidates`):

1. ``$MAS_RUKF_CACHE_DIR`` (set it to ``off`` to compile in memory, without a cache);
2. ``$NUMBA_CACHE_DIR/mas-rukf-env``;
3. the user cache directory: ``platformdirs.user_cache_dir("mas-rukf-env")/numba``
   (``$XDG_CACHE_HOME`` or ``~/.cache`` on Linux, ``~/Library/Caches`` on macOS,
   ``%LOCALAPPDATA%`` on Windows);
4. ``<tempdir>/mas-rukf-env-<uid>/numba``, created private (mode 0700) and used only if it is
   owned by this user and writable by nobody else (the cache holds pickles: another user's files
   must never be loaded).

A root is usable when its keyed directory can be created and written, or when it already holds
a cache for this key (a read-only, prebuilt cache, for example a container image's: what it lacks
is compiled in memory, with one warning, and not saved). When no root is usable the functions
are compiled in memory in every process (``cache=False``) and one ``RuntimeWarning`` says so.

numba's index files are pickles: whoever can write the keyed directory or a file in it can run
code as this user when a cached function is loaded. So every location, whatever gave it (an
environment variable, the user cache, the temporary directory, a read-only prebuilt cache), must
pass :func:`trust_problem` (the directory and its files belong to this user or root and nobody
else can write them); one that does not is refused with a one-line ``RuntimeWarning`` naming the
reason, and the functions are compiled in memory (no other location is tried: the one that was
asked for is not silently replaced).
Only this package's functions are affected: ``NUMBA_CACHE_DIR`` and numba's global configuration
are left as they are.

:func:`cache_info` tells where the cache is (``mas-rukf warmup --info`` prints it);
``mas-rukf warmup`` compiles everything into it (see ``docs/install.md``).

The first compilation of a process (a signature the cache does not hold) logs one line to stderr
through the ``mas_rukf_env.compile`` logger (level WARNING; silence it with
``logging.getLogger("mas_rukf_env.compile").setLevel(logging.ERROR)``): what is compiled, about
how long it takes, and where it is cached, so that a first run does not look like a hang.
The caller waits for the compiler, as with numba's own ``njit``: the plain-Python twins that
once ran meanwhile were removed after measuring them (``docs/performance.md``), and
``$MAS_RUKF_INTERPRET``, their switch, is ignored with one warning.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import logging
import os
import stat
import sys
import tempfile
import threading
import warnings
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import numba
import numpy as np

from .._version import __version__
from . import _numba_compat as compat

__all__ = [
    "ENV_VAR",
    "CacheLocation",
    "DirectCall",
    "c64",
    "cache_info",
    "cache_stats",
    "candidates",
    "chain_problem",
    "choose",
    "dispatchers",
    "env_key",
    "function_key",
    "is_cached",
    "may_use",
    "njit",
    "trust_problem",
]

ENV_VAR = "MAS_RUKF_CACHE_DIR"
CHECK_VAR = "MAS_RUKF_CHECK_SIGNATURES"

OFF = ("off", "none", "no", "false", "0")
"""The values that turn an ``$MAS_RUKF_...`` switch off."""
INTERPRET_VAR = "MAS_RUKF_INTERPRET"
"""The switch of the removed plain-Python twins: set, it is ignored with one warning."""
CORE_DIR = Path(__file__).resolve().parent


@dataclasses.dataclass(frozen=True)
class CacheLocation:
    """Where the compiled core functions are cached in this process.

    Attributes:
        path: the keyed cache directory; ``None`` when nothing is cached (compiled in memory).
        source: which candidate gave it: ``"MAS_RUKF_CACHE_DIR"``, ``"NUMBA_CACHE_DIR"``,
            ``"user"``, ``"temp"``; ``"off"`` (``MAS_RUKF_CACHE_DIR=off``), ``"untrusted"`` (the
            first existing keyed directory failed :func:`trust_problem`, see ``tried``), ``"none"`` (no
            candidate was usable) or ``"plain-numba"`` (a numba outside the tested range:
            :mod:`._numba_compat`).
        key: the cache folder's key (:func:`env_key`; each function has its own, :func:`function_key`).
        writable: whether new compilations are saved (``False`` for a read-only prebuilt cache).
        tried: the candidates skipped before it, as ``(source, directory, reason)``.
    """

    path: str | None
    source: str
    key: str
    writable: bool
    tried: tuple[tuple[str, str, str], ...] = ()


def env_key(version: str = __version__) -> str:
    """The cache folder's key: a digest of ``version``, numba's, numpy's and Python's versions
    and the platform (what every function's machine code depends on besides its own sources)."""
    h = hashlib.sha256()
    parts = (version, numba.__version__, np.__version__, f"{sys.version_info[0]}.{sys.version_info[1]}")
    for part in (*parts, sys.platform, KEY_SCHEME):
        h.update(part.encode() + b"\0")
    return h.hexdigest()[:24]


KEY_SCHEME = "per-function-1"
"""The version of :func:`function_key`'s recipe (a new recipe gives every function a new key)."""
PACKAGE = __name__.split(".")[0]

_FUNCTION_KEYS: dict[tuple[Any, str], str] = {}  # (py_func, its options) -> key
_KEYING: set[Any] = set()
_UNKNOWN: dict[str, set[str]] = {}
"""Per function (module.qualname): the globals :func:`function_key` could not classify, keyed
by the whole defining module's bytes instead (the tests require none)."""


def _code_names(code: Any) -> set[str]:
    """Every global or attribute name ``code`` and the code objects nested in it name."""
    names = set(code.co_names)
    for const in code.co_consts:
        if hasattr(const, "co_names"):
            names |= _code_names(const)
    return names


def _file_digest(module_name: str) -> str:
    mod = sys.modules.get(module_name)
    path = getattr(mod, "__file__", None)
    if not path:
        return f"module:{module_name}"
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _const_digest(const: Any) -> str:
    """A code object's constant as text that is the same in every process (a frozenset's
    elements sorted: their order follows the string hash seed)."""
    if hasattr(const, "co_code"):
        return _code_digest(const)
    if isinstance(const, tuple):
        return "(" + ",".join(_const_digest(c) for c in const) + ")"
    if isinstance(const, frozenset):
        return "frozenset(" + ",".join(sorted(_const_digest(c) for c in const)) + ")"
    return f"{type(const).__name__}:{const!r}"


def _code_digest(code: Any) -> str:
    """What numba compiles of a code object: its bytecode, constants (nested code objects
    digested alike) and names; not its line numbers (a function moved down keeps its key)."""
    h = hashlib.sha256(code.co_code)
    for const in code.co_consts:
        h.update(_const_digest(const).encode() + b"\0")
    for part in (code.co_names, code.co_varnames, code.co_freevars, code.co_cellvars):
        h.update(repr(part).encode())
    h.update(
        repr((code.co_argcount, code.co_posonlyargcount, code.co_kwonlyargcount, code.co_flags)).encode()
    )
    return h.hexdigest()


def _source(obj: Any) -> str:
    if hasattr(obj, "__code__"):
        return "code:" + _code_digest(obj.__code__)
    import inspect

    try:
        return inspect.getsource(obj)
    except (OSError, TypeError):
        return _file_digest(getattr(obj, "__module__", "") or "")


def _value_digest(value: Any, names: set[str], owner: str) -> str:
    """What of ``value`` (a global or closure value a compiled function names) its machine code
    depends on, as text. ``names``: every name the function uses (for a module's attributes)."""
    if hasattr(value, "py_func") and hasattr(value, "targetoptions"):  # a numba dispatcher
        return "dispatcher:" + function_key(value.py_func, value.targetoptions)
    if isinstance(value, bool | int | float | complex | str | bytes | type(None)):
        return f"{type(value).__name__}:{value!r}"
    if isinstance(value, np.ndarray):
        data = hashlib.sha256(np.ascontiguousarray(value).tobytes()).hexdigest()
        return f"array:{value.dtype.str}:{value.shape}:{data}"
    if isinstance(value, np.generic):
        return f"{value.dtype.str}:{value!r}"
    if isinstance(value, tuple | list):
        return "(" + ",".join(_value_digest(v, names, owner) for v in value) + ")"
    module = getattr(value, "__module__", None) or ""
    if isinstance(value, type(sys)):  # a module: the attributes the function names
        if not value.__name__.startswith(PACKAGE + "."):
            return f"module:{value.__name__}"  # numpy, math, numba: their versions are in env_key
        attrs = sorted(n for n in names if hasattr(value, n))
        return (
            f"module:{value.__name__}{{"
            + ";".join(f"{n}={_value_digest(getattr(value, n), names, owner)}" for n in attrs)
            + "}"
        )
    if isinstance(value, type) or (callable(value) and hasattr(value, "__code__")):
        if not module.startswith(PACKAGE):
            return f"{module}.{getattr(value, '__qualname__', type(value).__name__)}"
        return f"source:{module}:{_source(value)}"
    if module.startswith(("numba", "numpy", "math", "builtins", "llvmlite")) or type(
        value
    ).__module__.startswith(("numba.core.types", "numpy")):
        return f"{type(value).__module__}.{type(value).__qualname__}:{value!s}"
    # an intrinsic, an overload: keyed by the whole module that defines it
    where = module if module.startswith(PACKAGE) else type(value).__module__
    _UNKNOWN.setdefault(owner, set()).add(f"{type(value).__module__}.{type(value).__qualname__}")
    return f"file:{where}:{_file_digest(where)}"


def function_key(py_func: Callable[..., Any], options: Any = None) -> str:
    """The cache key of compiled function ``py_func``: :func:`env_key`, its compile options, its
    own source and, recursively, what it names: the keys of the compiled functions it calls,
    the values of the constants, the sources of the classes and functions of this package it
    uses (through module attributes, closures and defaults too). An edit of one stage gives a
    new key to that stage and to the functions that call it, and to nothing else (the former
    key hashed every core file: any edit recompiled everything). Computed at the function's
    first cache lookup, when every callee is defined."""
    opts = repr(sorted((options or {}).items()))
    memo = _FUNCTION_KEYS.get((py_func, opts))
    if memo is not None:
        return memo
    owner = f"{py_func.__module__}.{py_func.__qualname__}"
    if py_func in _KEYING:  # (recursion: the function's own key is being computed above)
        return f"self:{owner}"
    _KEYING.add(py_func)
    try:
        h = hashlib.sha256()
        h.update(env_key().encode() + b"\0" + owner.encode() + b"\0")
        h.update(opts.encode() + b"\0")
        h.update(_source(py_func).encode() + b"\0")
        code = py_func.__code__
        names = _code_names(code)
        glb = py_func.__globals__
        for n in sorted(names):
            if n in glb:
                h.update(f"{n}={_value_digest(glb[n], names, owner)}".encode() + b"\0")
        for n, cell in zip(code.co_freevars, py_func.__closure__ or ()):
            h.update(f"closure {n}={_value_digest(cell.cell_contents, names, owner)}".encode() + b"\0")
        for i, d in enumerate(py_func.__defaults__ or ()):
            h.update(f"default {i}={_value_digest(d, names, owner)}".encode() + b"\0")
        key = h.hexdigest()[:24]
    finally:
        _KEYING.discard(py_func)
    _FUNCTION_KEYS[(py_func, opts)] = key
    return key


def _uid() -> str:
    if hasattr(os, "getuid"):
        return str(os.getuid())
    import getpass  # Windows

    return getpass.getuser()


def _user_cache_dir() -> str | None:
    try:
        import platformdirs  # a dependency
    except ImportError:
        return None
    try:
        return str(platformdirs.user_cache_dir("mas-rukf-env", appauthor=False))
    except Exception:  # no home directory to expand, say
        return None


def candidates() -> list[tuple[str, str]]:
    """The cache roots in the order they are tried, as ``(source, directory)``, from the
    environment (``MAS_RUKF_CACHE_DIR``, ``NUMBA_CACHE_DIR``), the user cache directory and the
    temporary directory."""
    out = []
    if os.environ.get(ENV_VAR):
        out.append((ENV_VAR, os.environ[ENV_VAR]))
    if os.environ.get("NUMBA_CACHE_DIR"):
        out.append(("NUMBA_CACHE_DIR", os.path.join(os.environ["NUMBA_CACHE_DIR"], "mas-rukf-env")))
    user = _user_cache_dir()
    if user:
        out.append(("user", os.path.join(user, "numba")))
    out.append(("temp", os.path.join(tempfile.gettempdir(), f"mas-rukf-env-{_uid()}", "numba")))
    return out


def _entry_problem(path: str, st: os.stat_result, want_dir: bool) -> str | None:
    """Why one cache entry (``st`` from ``os.lstat(path)``) may be another user's, or None."""
    kind_ok = stat.S_ISDIR(st.st_mode) if want_dir else stat.S_ISREG(st.st_mode)
    if not kind_ok:
        what = "a directory" if want_dir else "a regular file"
        return f"{path} is not {what} (or is a symbolic link)"
    if os.name == "nt":  # no POSIX owner or mode bits to check
        return None
    if st.st_uid not in (os.getuid(), 0):
        return f"{path} is owned by uid {st.st_uid}, not by this user or root"
    if st.st_mode & 0o022:
        return f"{path} is writable by {'group' if st.st_mode & 0o020 else 'others'} (mode {st.st_mode & 0o777:o})"
    return None


def _private_group(gid: int) -> bool:
    """Whether group ``gid`` is this user's own (a user private group: named as the user, no
    other member), so that a folder of ours writable by it is writable by us alone."""
    try:
        import grp
        import pwd

        group = grp.getgrgid(gid)
        user = pwd.getpwuid(os.getuid()).pw_name
    except (ImportError, KeyError, OSError):
        return False
    return gid == os.getgid() and group.gr_name == user and set(group.gr_mem) <= {user}


def _parent_problem(path: str, st: os.stat_result) -> str | None:
    """Why another user could rename or replace an entry of folder ``path`` (``st`` from
    ``os.lstat``), or None: it must be a real folder owned by this user or root, and writable by
    nobody else unless it has the sticky bit (``/tmp``: others cannot rename our entries)."""
    if not stat.S_ISDIR(st.st_mode):
        return f"{path} is not a directory (or is a symbolic link)"
    if st.st_uid not in (os.getuid(), 0):
        return f"{path} is owned by uid {st.st_uid}, not by this user or root"
    if st.st_mode & stat.S_ISVTX:
        return None
    if st.st_mode & 0o002:
        return f"{path} is writable by others (mode {st.st_mode & 0o777:o}, no sticky bit)"
    if st.st_mode & 0o020 and not (st.st_uid == os.getuid() and _private_group(st.st_gid)):
        return f"{path} is writable by group {st.st_gid} (mode {st.st_mode & 0o777:o}, no sticky bit)"
    return None


def chain_problem(folder: str) -> str | None:
    """Why another user could swap ``folder`` or one of its parents, up to ``/``, or None.

    ``folder`` is resolved first (symbolic links followed); then every component of the real
    path must pass :func:`_parent_problem`. A cache folder whose parent another user can write
    could be replaced by theirs after it was checked: its pickles would then run as this user.
    """
    if os.name == "nt":  # no POSIX owner or mode bits to check
        return None
    try:
        p = os.path.realpath(folder)
        while True:
            problem = _parent_problem(p, os.lstat(p))
            if problem is not None:
                return problem
            up = os.path.dirname(p)
            if up == p:
                return None
            p = up
    except OSError as e:
        return f"{folder}: {type(e).__name__}: {e.strerror or e}"


def trust_problem(folder: str) -> str | None:
    """Why the compiled code cached in ``folder`` must not be loaded, or None when it may be.

    The one rule for every cache location. numba's ``*.nbi`` index files are pickles, read at
    the first call of a cached function, so whoever can write the folder, one of its files or
    one of its parents runs code as this user. ``folder`` must be a directory, not a symbolic
    link, owned by this user or root and not writable by group or others; every entry in it
    must be a regular file (no symbolic link) with the same owner and mode rule; its parents,
    after resolving symbolic links, must pass :func:`chain_problem`. On Windows only the kinds
    are checked.

    Checked when the location is chosen and again before every load from it (:func:`may_use`).
    """
    try:
        problem = _entry_problem(folder, os.lstat(folder), want_dir=True)
        if problem is not None:
            return problem
        with os.scandir(folder) as entries:
            for entry in entries:
                problem = _entry_problem(entry.path, entry.stat(follow_symlinks=False), want_dir=False)
                if problem is not None:
                    return problem
    except OSError as e:
        return f"{folder}: {type(e).__name__}: {e.strerror or e}"
    return chain_problem(os.path.dirname(os.path.abspath(folder)))


def _private(d: str) -> str | None:
    """Create ``d`` (mode 0700) if needed; a reason why it must not be used, or None."""
    try:
        os.makedirs(d, mode=0o700, exist_ok=True)
        return _entry_problem(d, os.lstat(d), want_dir=True)
    except OSError as e:
        return f"{type(e).__name__}: {e.strerror or e}"


def _writable(path: str) -> str | None:
    """Create ``path`` and write a file into it; a reason why that failed, or None."""
    try:
        # 0755 whatever the umask (002 is common), for every folder created here: the folder
        # and its parents must pass trust_problem
        missing = []
        p = os.path.abspath(path)
        while not os.path.isdir(p) and os.path.dirname(p) != p:
            missing.append(p)
            p = os.path.dirname(p)
        for d in reversed(missing):
            with contextlib.suppress(FileExistsError):
                os.mkdir(d, 0o755)
                os.chmod(d, 0o755)
        tempfile.TemporaryFile(dir=path).close()
    except OSError as e:
        return f"{type(e).__name__}: {e.strerror or e}"
    return None


def _populated(path: str) -> bool:
    try:
        return any(name.endswith(".nbi") for name in os.listdir(path))
    except OSError:
        return False


def choose(roots: Iterable[tuple[str, str]], key: str, version: str = __version__) -> CacheLocation:
    """The first usable root of ``roots`` (``(source, directory)`` pairs) for ``key``.

    A root is used when ``<root>/<version>-<key>`` can be created and written, or, read-only,
    when it already holds a cache; ``"temp"`` roots must also be private (:func:`candidates`).
    A keyed directory that exists but fails :func:`trust_problem` stops the search: no cache
    (``source="untrusted"``, the reason in ``tried``). ``MAS_RUKF_CACHE_DIR=off`` stops it too.
    """
    tried: list[tuple[str, str, str]] = []
    for source, root in roots:
        if source == ENV_VAR and root.strip().lower() in OFF:
            return CacheLocation(None, "off", key, False, tuple(tried))
        # the real folder (symbolic links resolved once, here): a link re-pointed later is not
        # followed again, and the real path's parents are what trust_problem checks
        path = os.path.join(os.path.realpath(root), f"{version}-{key}")
        private = _private(os.path.dirname(root)) if source == "temp" else None
        unwritable = private or _writable(path)
        if unwritable is not None and not (private is None and _populated(path)):
            tried.append((source, path, unwritable))
            continue
        distrust = trust_problem(path)
        if distrust is not None:
            tried.append((source, path, distrust))
            return CacheLocation(None, "untrusted", key, False, tuple(tried))
        return CacheLocation(path, source, key, unwritable is None, tuple(tried))
    return CacheLocation(None, "none", key, False, tuple(tried))


_lock = threading.Lock()
_location: CacheLocation | None = None
_ASKED = (ENV_VAR, "NUMBA_CACHE_DIR")  # candidates a user set: skipping one says so
_refused: set[str] = set()
_warned: set[str] = set()


def _warn_once(tag: str, msg: str) -> None:
    if tag not in _warned:
        _warned.add(tag)
        warnings.warn(msg, RuntimeWarning, stacklevel=3)


def cache_info() -> CacheLocation:
    """Where this process caches the compiled core (chosen once, at the first compiled function)."""
    global _location
    with _lock:
        if _location is None and not compat.ENABLED:
            # (plain numba.njit: nothing is cached; the compat module's warning said why)
            _location = CacheLocation(None, "plain-numba", env_key(), False)
        if _location is None:
            _location = choose(candidates(), env_key())
            if _location.source == "untrusted":
                source, _, why = _location.tried[-1]
                _warn_once(
                    "untrusted",
                    f"mas_rukf_env: refusing the compiled-code cache of {source} ({why}; its pickles "
                    "could run another user's code); compiling in memory, without a cache",
                )
            elif _location.source == "none":
                tried = "; ".join(f"{s} {p}: {why}" for s, p, why in _location.tried)
                _warn_once(
                    "none",
                    "mas_rukf_env: no usable cache directory for the compiled kernels "
                    f"({tried}); every process compiles them again (30-60 s). Set {ENV_VAR} to a "
                    "writable directory (or to 'off' to silence this).",
                )
            elif _location.source != "off" and _location.tried and _location.tried[0][0] in _ASKED:
                source, path, why = _location.tried[0]
                where = _location.path or "memory, without a cache"
                _warn_once(
                    "asked",
                    f"mas_rukf_env: the compiled-code cache of ${source} ({path}) is not usable "
                    f"({why}); caching in {where} instead",
                )
        return _location


def may_use(folder: str) -> bool:
    """Whether machine code may be loaded from (and saved to) ``folder`` now: it passes
    :func:`trust_problem` at this moment, not only when it was chosen (a parent that became
    writable by others, a swapped folder, a planted file). A folder that fails is refused for
    the rest of the process, with one ``RuntimeWarning`` naming the reason; its functions are
    compiled in memory."""
    if folder in _refused:
        return False
    why = trust_problem(folder)
    if why is None:
        return True
    _refused.add(folder)
    _warn_once(
        "refused-now",
        f"mas_rukf_env: refusing the compiled-code cache {folder} now ({why}; its pickles could "
        "run another user's code); compiling in memory from here on",
    )
    return False


LOCK_NAME = "save.lock"

try:
    import fcntl as _fcntl
except ImportError:  # Windows
    _fcntl = None  # type: ignore[assignment]
SAVE_LOCK = _fcntl is not None
"""Whether saves into a cache folder hold its lock (:func:`_save_lock`): ``flock`` exists here."""


@contextlib.contextmanager
def _save_lock(folder: str) -> Iterator[None]:
    """Hold an exclusive lock on ``folder/save.lock`` (``flock``; a no-op where there is none).

    numba's save reads the index, picks the first free data-file number and writes both: two
    processes saving different signatures of one function at once could both pick ``.1.nbc``,
    and the index of one would then name the other's machine code. Under the lock the
    read-pick-write is one step per cache folder for every process that shares it (warmup's
    workers, two trainings started on an empty cache, a cluster's workers)."""
    if _fcntl is None:  # Windows: no lock (mas-rukf warmup compiles in one process there)
        yield
        return
    flags = os.O_WRONLY | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0)
    fd = os.open(os.path.join(folder, LOCK_NAME), flags, 0o644)
    try:
        _fcntl.flock(fd, _fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def _locate(py_func: Callable[..., Any]) -> tuple[str, str] | None:
    """The keyed folder and the function's own key (the index's stamp) that ``py_func`` caches
    under."""
    loc = cache_info()
    return None if loc.path is None else (loc.path, function_key(py_func, _OPTIONS.get(py_func)))


def _save_failed(folder: str, e: OSError) -> None:
    _warn_once(
        "save",
        f"mas_rukf_env: cannot save compiled code to {folder} ({e}); it is kept in memory for this process",
    )


# numba's per-function cache in the keyed folder (:func:`_numba_compat.function_cache_class`):
# files mode 0644 less the umask (numba's 0666 would be group-writable under a umask of 002,
# and refused by trust_problem at the next start), saves under the folder's lock, loads and
# saves only while :func:`may_use`, a failed save (a read-only prebuilt cache) warns once and
# keeps the machine code in memory. None with a numba the compat module does not know.
_FunctionCache: type | None = (
    compat.function_cache_class(
        locate=_locate,
        save_lock=lambda folder: _save_lock(folder),
        may_use=lambda folder: may_use(folder),
        save_failed=_save_failed,
    )
    if compat.ENABLED
    else None
)


_DISPATCHERS: list[Any] = []
_OPTIONS: dict[Any, Any] = {}  # py_func -> its dispatcher's compile options (its key hashes them)
COMPILE_LOG = logging.getLogger("mas_rukf_env.compile")
"""The compile logger: one line when a process starts compiling."""
_announced = threading.Event()


def _interpret_gone() -> bool:
    """Log one warning when ``$MAS_RUKF_INTERPRET`` (the removed twins' switch) is set; it is
    otherwise ignored. Returns whether it was set."""
    if os.environ.get(INTERPRET_VAR) is None:
        return False
    COMPILE_LOG.warning(
        "mas_rukf_env: MAS_RUKF_INTERPRET is gone: the kernels always compile first (docs/install.md); "
        "ignoring MAS_RUKF_INTERPRET=%s",
        os.environ[INTERPRET_VAR],
    )
    return True


_interpret_gone()

# called with (function name, signature) at every cache miss, just before numba compiles it
COMPILE_LISTENERS: list[Callable[[str, Any], None]] = []


def _announce_compile(name: str) -> None:
    """Log, once per process, that compiling has begun (with the first function's name)."""
    if _announced.is_set():
        return
    _announced.set()
    path = cache_info().path
    where = (
        f"cached in {path}: later processes load it in well under a second"
        if path is not None
        else "compiled in memory, without a cache: every process compiles again"
    )
    COMPILE_LOG.warning(
        "mas_rukf_env: compiling the closed-loop kernels for this configuration (first: %s); "
        "this takes about 30 s to 3 min on a 2-core machine; %s ('mas-rukf warmup' compiles "
        "every signature ahead of time)",
        name,
        where,
    )


def _announce_misses(disp: Any) -> None:
    """Make ``disp``'s cache lookups announce the first miss (a compilation follows it)."""

    def wrap(load: Callable[..., Any]) -> Callable[..., Any]:
        def load_overload(sig: Any, target_context: Any) -> Any:
            data = load(sig, target_context)
            if data is None:
                _announce_compile(disp.py_func.__name__)
                for listener in list(COMPILE_LISTENERS):
                    listener(disp.py_func.__name__, sig)
            return data

        return load_overload

    compat.wrap_load_overload(disp, wrap)


def njit(*args: Any, cache: bool = False, **options: Any) -> Any:
    """``numba.njit`` whose ``cache=True`` caches in :func:`cache_info`'s directory (no cache
    when there is none) instead of numba's locations. Used as ``@njit`` or ``@njit(**options)``.

    A call from Python that finds no machine code (in memory or in the cache) compiles it in the
    calling thread, as numba does.

    With a numba :mod:`._numba_compat` does not know (``compat.ENABLED`` false) this is plain
    ``numba.njit(**options)``: no cache of the package's own (one warning at import said so)."""

    def decorate(func: Callable[..., Any]) -> Any:
        disp = numba.njit(**options)(func)
        _DISPATCHERS.append(disp)
        if _FunctionCache is None:
            return disp
        if cache and cache_info().path is not None:
            _OPTIONS[disp.py_func] = disp.targetoptions
            maker = _FunctionCache
            compat.set_cache(disp, compat.LazyCache(lambda: maker(disp.py_func)))
        _announce_misses(disp)
        return disp

    if args:
        if len(args) == 1 and callable(args[0]) and not options:
            return decorate(args[0])
        raise TypeError(f"njit: only keyword options are supported here, got positional {args!r}")
    return decorate


def dispatchers() -> list[Any]:
    """Every dispatcher :func:`njit` made so far, in the order they were made."""
    return list(_DISPATCHERS)


def is_cached(disp: Any) -> bool:
    """Whether ``disp`` saves its machine code to this package's cache."""
    return _FunctionCache is not None and compat.has_cache(disp, _FunctionCache)


def cache_stats() -> dict[str, int]:
    """Compiled signatures of the core functions so far in this process: ``loaded`` from the
    cache, ``compiled`` (not in the cache), over ``functions`` dispatchers."""
    loaded = sum(sum(d.stats.cache_hits.values()) for d in _DISPATCHERS)
    compiled = sum(sum(d.stats.cache_misses.values()) for d in _DISPATCHERS)
    return {"functions": len(_DISPATCHERS), "loaded": int(loaded), "compiled": int(compiled)}


def c64(a: Any) -> np.ndarray:
    """``a`` as a C-contiguous float64 array (itself when it is one): the one layout a
    :class:`DirectCall` of a float64 array argument was compiled for."""
    return np.ascontiguousarray(a, dtype=np.float64)


class DirectCall:
    """Call one compiled overload of a dispatcher without numba's per-call type dispatch.

    numba types every argument of every call before it picks the machine code; for the kernel's
    records (about 90 arrays and scalars in NamedTuples) that costs ~9 us per call, 8 % of a
    one-scenario ``sim.step``. The callers build those records themselves, always with the same
    types (C-contiguous float64 / int64 / bool arrays, see ``sim._c``), so the first call goes
    through the dispatcher and every later one straight to the overload it compiled or loaded.

    ``$MAS_RUKF_CHECK_SIGNATURES=1`` (the test suite sets it) types every call again and raises
    ``TypeError`` when the types differ from the first call's: a caller that passes, say, a
    float32 or a strided array would otherwise be read with the wrong layout.
    """

    def __init__(self, dispatcher: Any) -> None:
        self.dispatcher = dispatcher
        self._entry: Callable[..., Any] | None = None
        self._sig: tuple[Any, ...] | None = None
        self._check = False

    @property
    def ready(self) -> bool:
        """Whether the first call has picked the machine code (later calls may come from
        several threads at once)."""
        return self._entry is not None

    def _signature(self, args: tuple[Any, ...]) -> tuple[Any, ...]:
        return tuple(self.dispatcher.typeof_pyval(a) for a in args)

    def __call__(self, *args: Any) -> Any:
        entry = self._entry
        if entry is None:
            out = self.dispatcher(*args)
            sig = self._signature(args)
            compiled = self.dispatcher.overloads.get(sig)
            if compiled is None:
                return out  # (no overload for these exact types: the next call goes through numba again)
            self._entry = compiled.entry_point
            self._sig = sig
            self._check = os.environ.get(CHECK_VAR, "").lower() not in ("", *OFF)
            return out
        if self._check:
            sig = self._signature(args)
            if sig != self._sig:
                raise TypeError(
                    f"{self.dispatcher.__name__}: argument types changed from the first call "
                    f"({self._sig}) to {sig}; build the records with the same dtypes and layout"
                )
        return entry(*args)
