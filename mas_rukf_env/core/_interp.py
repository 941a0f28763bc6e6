"""A first run that does not wait for the compiler: the core's functions run as plain Python
(their *twins*) while a child process compiles them.

A process whose cache lacks a signature used to stop at its first env step for the whole
compilation (45-90 s on a 2-core machine). With this module, a call from Python of a core
function that has neither machine code in memory nor in the cache runs its twin instead: the
function's own Python source (``py_func``), with every compiled function it calls replaced by
that function's twin and numba-only pieces (the ``fma`` intrinsic) by exact Python equivalents
(:func:`register_python`). The twin gives the same bits as the machine code: the sources are
written so that both round alike (``tests/core/test_interpreted.py`` holds env steps, a vector
env and ``sim.step`` with each adaptive filter equal bit for bit). A twin reads the module
globals when it is built, as numba reads them when it compiles. Meanwhile a background thread
has the signature compiled into the cache by a child process (:class:`_Background`) and loads
it; every call after that runs the machine code.

How a call is routed (:func:`route`, installed as each dispatcher's ``_compile_for_args``, the
hook numba's dispatcher calls when no compiled overload matches the argument types):

* ``$MAS_RUKF_INTERPRET=off`` (or ``0``/``no``/``false``): compile in the calling thread, as
  numba does (the first call waits for the compiler);
* ``auto`` (the default): while the background thread is busy, run the twin and queue the
  signature; otherwise load the signature from the cache, and when the cache does not hold it
  (a compilation would start) queue it and run the twin. Only with a writable cache (and its
  save lock): without one a child's machine code could not reach this process, and a compiling
  thread shares the GIL with the twins (a first compilation took 223 s instead of 53 s), so the
  call compiles in the caller, as with ``off``;
* ``only``: always run the twin and never compile (for tests and debugging: everything is
  Python, and slow).

Functions whose one call runs a whole episode or batch (``interpret=False`` in
:func:`~._jit.njit`) are always compiled in the calling thread: their twin would take far longer
than the compiler. When one is not in the cache, ``auto`` first starts a child that compiles the
helpers ``mas-rukf warmup`` records, the last-asked first (:func:`_start_helpers`), so that the
compilation here loads them from the cache when it gets there.

A twin that raises (an exception the machine code would not raise, say a ``ZeroDivisionError``
of a Python float where numba gives ``inf``) does not reach the caller: its array arguments
are restored from a copy taken before the call, the call waits for the compilation and runs
the machine code.

At exit the child compiler is sent the rest of the queue and its stream ends: it compiles every
signature asked so far into the cache for the next process, then exits (one log line says so); a compilation on the thread is finished first when it can be saved. A
``fork`` takes numba's compiler lock while the background thread lives (the lock must not be
inherited held: it waits for a load or a compilation on the thread); the forked child starts
with an idle background compiler and compiles what it needs itself.
"""

from __future__ import annotations

import atexit
import contextlib
import copy
import logging
import math
import os
import pickle
import subprocess
import sys
import tempfile
import threading
import time
import types as pytypes
from collections import deque
from collections.abc import Callable, Iterator
from typing import Any, NamedTuple

import numpy as np
from numba.extending import is_jitted
from numba.typed import List as TypedList

from .. import _child
from . import _numba_compat as compat

__all__ = [
    "INTERPRET_VAR",
    "LOG",
    "OFF",
    "background",
    "forced",
    "interpret_mode",
    "job_for",
    "py_fma",
    "register_python",
    "route",
    "twin",
    "wait_compiled",
]

INTERPRET_VAR = "MAS_RUKF_INTERPRET"
_MODES = ("auto", "off", "only")
OFF = ("off", "none", "no", "false", "0")
"""The values that turn an ``$MAS_RUKF_...`` switch off (this module's and :mod:`._jit`'s)."""
LOG = logging.getLogger("mas_rukf_env.compile")
"""The compile logger: one line when a process starts compiling (:mod:`._jit`) or running twins."""


_forced: list[str] = []


def interpret_mode() -> str:
    """``$MAS_RUKF_INTERPRET`` as one of ``auto`` (the default), ``off``, ``only`` (or the mode
    of an enclosing :func:`forced`)."""
    if _forced:
        return _forced[-1]
    raw = os.environ.get(INTERPRET_VAR, "auto").strip().lower()
    if raw in OFF:
        return "off"
    if raw in ("", "1", "yes", "on", "true"):
        return "auto"
    if raw not in _MODES:
        raise ValueError(f"${INTERPRET_VAR}={raw!r}: expected one of {', '.join(_MODES)} (or off)")
    return raw


@contextlib.contextmanager
def forced(mode: str) -> Iterator[None]:
    """Route every call of this process by ``mode`` inside the block (``mas-rukf warmup``
    compiles with ``off``: it is there to fill the cache)."""
    if mode not in _MODES:
        raise ValueError(f"mode={mode!r}: expected one of {', '.join(_MODES)}")
    _forced.append(mode)
    try:
        yield
    finally:
        _forced.pop()


# ---------------------------------------------------------------------------------------------
# Twins
# ---------------------------------------------------------------------------------------------


_SPLIT = 134217729.0  # 2^27 + 1: Veltkamp's split of a double into two 26-bit halves


def py_fma(a: float, b: float, c: float) -> float:
    """``a * b + c`` rounded once, as ``llvm.fma``.

    Error-free transformations (Dekker's product, Knuth's sum) give the exact value as
    ``r + w + err``; ``r`` is the answer unless the remainder lies near a rounding boundary of
    ``r`` (a tie, a power of two) or a range the transformations do not cover (huge, tiny,
    zero, not finite): those go to :func:`_fma_exact`. 3x faster than that alone (0.8 against
    2.5 us); the twins of the fast sine and cosine call it ~200 000 times per env step.
    """
    a, b, c = float(a), float(b), float(c)  # (numpy scalars' arithmetic is 3x slower)
    p = a * b
    if not (
        (1e-280 < p < 1e280 or -1e280 < p < -1e-280)
        and -1e290 < a < 1e290
        and -1e290 < b < 1e290
        and -1e290 < c < 1e290
    ):
        if p == 0.0 and (a == 0.0 or b == 0.0) and c != 0.0:
            return c  # 0 * b + c (the fast sine's reduction of a small argument: q = 0)
        return _fma_exact(a, b, c)
    t = _SPLIT * a
    ah = t - (t - a)
    al = a - ah
    t = _SPLIT * b
    bh = t - (t - b)
    bl = b - bh
    e = ((ah * bh - p) + ah * bl + al * bh) + al * bl  # a * b = p + e exactly
    s = p + c
    z = s - p
    t = (p - (s - z)) + (c - z)  # p + c = s + t exactly
    u = t + e
    z = u - t
    err = (t - (u - z)) + (e - z)  # t + e = u + err exactly
    r = s + u
    if err == 0.0:
        return r  # a * b + c = s + u exactly, and r is s + u rounded once
    z = r - s
    w = (s - (r - z)) + (u - z)  # s + u = r + w exactly: a * b + c = r + w + err
    # r + w is s + u, err moves it a little further: r is still the nearest double unless that
    # crosses a rounding boundary (at half an ulp from r; a quarter below a power of two)
    if abs(w) + abs(err) < 0.5 * math.ulp(r) and math.frexp(r)[0] not in (0.5, -0.5):
        return r
    return _fma_exact(a, b, c)


def _fma_exact(a: float, b: float, c: float) -> float:
    """``a * b + c`` rounded once, in exact rational arithmetic (Python's ``int / int`` is
    correctly rounded)."""
    a, b, c = float(a), float(b), float(c)
    if not (math.isfinite(a) and math.isfinite(b)):
        return a * b + c
    if not math.isfinite(c):
        return c  # a finite product, however large, does not change an infinite (or nan) c
    na, da = a.as_integer_ratio()
    nb, db = b.as_integer_ratio()
    nc, dc = c.as_integer_ratio()
    dp = da * db
    if dp >= dc:
        n, d = na * nb + nc * (dp // dc), dp
    else:
        n, d = na * nb * (dc // dp) + nc, dc
    if n == 0:
        # an exact zero: +0 unless both the product and c are zeros of negative sign
        prod_neg = math.copysign(1.0, a) * math.copysign(1.0, b) < 0
        if a == 0.0 or b == 0.0:
            return -0.0 if prod_neg and math.copysign(1.0, c) < 0 else 0.0
        return 0.0
    try:
        return n / d
    except OverflowError:
        return math.inf if n > 0 else -math.inf


_PYTHON: dict[int, Any] = {}
_TWINS: dict[int, Callable[..., Any]] = {}
_MODULES: dict[str, Any] = {}
_CORE = __name__.rsplit(".", 1)[0]


def register_python(obj: Any, py: Any) -> None:
    """Use ``py`` for ``obj`` (a numba-only object: an intrinsic) in every twin."""
    _PYTHON[id(obj)] = py


class _ModuleTwin:
    """A core module as twins see it: its attributes converted (:func:`_convert`) on access."""

    def __init__(self, module: pytypes.ModuleType) -> None:
        self._module = module

    def __getattr__(self, name: str) -> Any:
        value = _convert(getattr(self._module, name))
        setattr(self, name, value)
        return value


def _convert(value: Any) -> Any:
    if id(value) in _PYTHON:
        return _PYTHON[id(value)]
    if is_jitted(value):
        return twin(value)
    if isinstance(value, pytypes.ModuleType) and value.__name__.startswith(_CORE):
        tw = _MODULES.get(value.__name__)
        if tw is None:
            tw = _MODULES[value.__name__] = _ModuleTwin(value)
        return tw
    return value


def twin(disp: Any) -> Callable[..., Any]:
    """The plain-Python twin of dispatcher ``disp`` (built once)."""
    tw = _TWINS.get(id(disp))
    if tw is not None:
        return tw
    f = disp.py_func
    g: dict[str, Any] = {}
    closure = None
    if f.__closure__ is not None:
        closure = tuple(pytypes.CellType(_convert(c.cell_contents)) for c in f.__closure__)
    tw = pytypes.FunctionType(f.__code__, g, f.__name__, f.__defaults__, closure)
    tw.__kwdefaults__ = f.__kwdefaults__
    tw.__qualname__ = f.__qualname__
    tw.__module__ = f.__module__
    tw.__doc__ = f.__doc__
    _TWINS[id(disp)] = tw  # before the globals: functions that call each other
    for k, v in f.__globals__.items():
        g[k] = _convert(v)
    return tw


# ---------------------------------------------------------------------------------------------
# The background compiler
# ---------------------------------------------------------------------------------------------


class _Background:
    """Compiles queued ``(dispatcher, signature)`` pairs away from the caller.

    One daemon thread takes what is queued, in batches. It compiles a batch in a child process
    (:mod:`._compile_worker`, started isolated, on a core of its own: numba's front end is
    Python, and a compiling thread would share the GIL with the twins, which made a first
    compilation 4x slower in a test) and then loads the batch from the cache; when the child
    fails (or for ``only``'s fallback without a cache) it compiles in the thread.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._queue: deque[tuple[Any, tuple[Any, ...]]] = deque()
        self._pending: set[tuple[int, tuple[Any, ...]]] = set()
        self._failed: dict[int, BaseException] = {}
        self._idle = threading.Event()
        self._idle.set()
        self._thread: threading.Thread | None = None
        self._started = 0.0
        self.compiled = 0
        self.child: subprocess.Popen[bytes] | None = None
        self._err: Any = None
        self._pipe = threading.Lock()  # the child's stdin, and _closing
        self._closing = False  # at exit: the child's stream has ended
        self._in_flight = 0

    @property
    def busy(self) -> bool:
        return not self._idle.is_set()

    def in_worker(self) -> bool:
        return threading.current_thread() is self._thread

    def failed(self, disp: Any) -> bool:
        return id(disp) in self._failed

    def submit(self, disp: Any, sig: tuple[Any, ...]) -> None:
        with self._lock:
            key = (id(disp), sig)
            if key in self._pending or disp.overloads.get(sig) is not None:
                return
            self._pending.add(key)
            self._queue.append((disp, sig))
            if self._idle.is_set():
                self._idle.clear()
                self._started = time.perf_counter()
                LOG.warning(
                    "mas_rukf_env: the cache (%s) has no machine code for %s: running the "
                    "kernels as plain Python (slow, the same results) while a child process "
                    "compiles them, about 1 min on a 2-core machine; the machine code takes "
                    "over when it is ready ('mas-rukf warmup' compiles everything ahead of time; "
                    "$%s=off waits for the compiler instead)",
                    _child_cache() or "none writable",
                    disp.py_func.__name__,
                    INTERPRET_VAR,
                )
            if self._thread is None or not self._thread.is_alive():
                self._thread = threading.Thread(target=self._run, name="mas-rukf-compile", daemon=True)
                self._thread.start()

    def _run(self) -> None:
        while True:
            with self._lock:
                if not self._queue:
                    self._end_child()  # it has answered every batch: it exits at once
                    if self.compiled:  # (before the waiters wake: one may exit at once)
                        LOG.warning(
                            "mas_rukf_env: background compilation done in %.1f s; the kernels "
                            "run as machine code from now on",
                            time.perf_counter() - self._started,
                        )
                    self._idle.set()
                    return
                batch = list(self._queue)
                self._queue.clear()
                self._in_flight = len(batch)
            self._out_of_process(batch)
            self._in_flight = 0
            for disp, sig in batch:
                try:
                    disp.compile(sig)  # a load from the cache when the child compiled it
                    self.compiled += 1
                except BaseException as exc:
                    self._failed[id(disp)] = exc
                finally:
                    with self._lock:
                        self._pending.discard((id(disp), sig))

    def _out_of_process(self, batch: list[tuple[Any, tuple[Any, ...]]]) -> bool:
        """Compile ``batch`` into the cache in the child process; ``False`` when it cannot.

        One child serves the process's batches: each goes to it pickled over its stdin, never
        through a file, and it answers one line per batch (:mod:`._compile_worker`)."""
        where = _child_cache()
        jobs = [job_for(disp, sig) for disp, sig in batch]
        if where is None or any(j is None for j in jobs):
            return False  # a child's machine code would not reach this process
        try:
            with self._pipe:
                if self._closing:
                    return False
                child = self._child_for(where)
                assert child.stdin is not None and child.stdout is not None
                pickle.dump(jobs, child.stdin)
                child.stdin.flush()
            answer = child.stdout.readline().decode(errors="replace").strip()
        except (OSError, ValueError, pickle.PicklingError) as exc:
            LOG.warning("mas_rukf_env: no background compiler process (%s); compiling here", exc)
            self._stop_child()
            return False
        if answer == "ok":
            return True
        if not answer:  # the child died: its exit status and the end of its stderr
            rc = child.wait()
            answer = f"exit {rc}: {self._child_err_tail()}"
            self._stop_child()
        LOG.warning(
            "mas_rukf_env: the background compiler process failed (%s); compiling in this process",
            answer,
        )
        return False

    def _child_for(self, where: str) -> subprocess.Popen[bytes]:
        """The running child compiler, started when there is none (under ``self._pipe``)."""
        if self.child is not None and self.child.poll() is None:
            return self.child
        self._err = tempfile.TemporaryFile()  # (unlinked at once: nothing left in the temp folder)
        self.child = subprocess.Popen(
            _child.command(f"{_CORE}._compile_worker"),
            env=_child_env(where),
            cwd=_child.child_cwd(),
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._err,
        )
        return self.child

    def _child_err_tail(self) -> str:
        if self._err is None:
            return ""
        self._err.seek(0)
        return " | ".join(self._err.read().decode(errors="replace").strip().splitlines()[-3:])

    def _end_child(self) -> None:
        """End the idle child's stream (it exits after its last answer)."""
        with self._pipe:
            child, self.child = self.child, None
            if child is not None and child.stdin is not None:
                with contextlib.suppress(OSError, ValueError):
                    child.stdin.close()

    def _stop_child(self) -> None:
        child, self.child = self.child, None
        if child is not None:
            with contextlib.suppress(OSError, ValueError):
                if child.stdin is not None:
                    child.stdin.close()
            with contextlib.suppress(OSError):
                child.kill()
            child.wait()

    def hand_over(self) -> tuple[int, int] | None:
        """At exit: send the child the rest of the queue and end its stream, so that it finishes
        every signature asked so far after this process is gone. ``(pid, signatures)``, or
        ``None`` when no child runs (nothing is then compiled after the exit)."""
        with self._lock, self._pipe:  # (in this order everywhere)
            self._closing = True
            child = self.child
            if child is None or child.poll() is not None or child.stdin is None:
                return None
            rest = list(self._queue)
            self._queue.clear()
            jobs = [j for j in (job_for(d, s) for d, s in rest) if j is not None]
            count = len(jobs) + self._in_flight
            try:
                if jobs:
                    pickle.dump(jobs, child.stdin)
                child.stdin.close()
            except (OSError, ValueError, pickle.PicklingError):
                return None
            return child.pid, count

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the queue is compiled; ``False`` on a timeout."""
        return self._idle.wait(timeout)


class CacheHooks(NamedTuple):
    """What this module asks of the cache (:mod:`._jit`, which imports this one and hands them
    over with :func:`bind_cache` when it is imported, so that neither imports the other back)."""

    child_cache: Callable[[], str | None]
    """The cache folder a child compiler can fill for this process (writable, with the save
    lock, trusted now), or ``None``."""
    is_cached: Callable[[Any], bool]
    """Whether a dispatcher's machine code is saved in the cache."""


_cache_hooks: CacheHooks | None = None


def bind_cache(hooks: CacheHooks) -> None:
    """Connect the cache's queries (:class:`CacheHooks`); until then no child compiles."""
    global _cache_hooks
    _cache_hooks = hooks


def _child_cache() -> str | None:
    """The cache folder a child compiler can fill for this process (:class:`CacheHooks`)."""
    return _cache_hooks.child_cache() if _cache_hooks is not None else None


def _child_env(cache: str) -> dict[str, str]:
    """A child compiler's environment: this process's, compiling in the caller, into ``cache``
    (the keyed folder, an absolute real path). Its import path is not taken from here: the
    child runs isolated (``python -I``) with this process's own (:mod:`mas_rukf_env._child`)."""
    env = dict(os.environ)
    env[INTERPRET_VAR] = "off"
    env["MAS_RUKF_CACHE_DIR"] = os.path.dirname(os.path.abspath(cache))
    return env


_helpers_child: list[subprocess.Popen[bytes]] = []


def _start_helpers() -> None:
    """Once per process, when a whole-episode function is about to compile here: a child
    compiles the helpers ``mas-rukf warmup`` records (:data:`~mas_rukf_env.warmup.HELPERS_FILE`),
    the last-asked first, so that this compilation loads them from the cache when it gets there
    (the warmup's trick for its critical path)."""
    where = _child_cache()
    if _helpers_child or where is None:
        return
    cmd = _child.command(f"{_CORE}._compile_worker", "--helpers")
    with contextlib.suppress(OSError):
        _helpers_child.append(
            subprocess.Popen(
                cmd,
                env=_child_env(where),
                cwd=_child.child_cwd(),
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )


def job_for(disp: Any, sig: tuple[Any, ...]) -> tuple[str, str, tuple[Any, ...]] | None:
    """``(module, global name, signature)`` by which a child process finds ``disp`` (``None``
    for a function it could not find, or whose machine code is not cached)."""
    mod = sys.modules.get(disp.py_func.__module__)
    if mod is None or _cache_hooks is None or not _cache_hooks.is_cached(disp):
        return None
    for name, value in vars(mod).items():
        if value is disp:
            return (mod.__name__, name, sig)
    return None


background = _Background()


def wait_compiled(timeout: float | None = None) -> bool:
    """Wait until the background thread has compiled what it was given (``True``), or for at
    most ``timeout`` seconds (``False`` if it is still busy)."""
    return background.wait(timeout)


def _at_exit() -> None:
    if background.busy:
        handed = background.hand_over()
        if handed is not None:
            pid, count = handed
            LOG.warning(
                "mas_rukf_env: the background compiler (process %d) goes on after this exit: it "
                "compiles the %d signatures asked so far into the cache for the next process",
                pid,
                count,
            )
            return
    if background.busy and _child_cache() is not None:
        LOG.warning(
            "mas_rukf_env: finishing the background compilation before exit, so that the next "
            "process loads it from the cache (Ctrl-C skips it)"
        )
        with contextlib.suppress(KeyboardInterrupt):
            background.wait()


_held_for_fork: list[Any] = []


def _before_fork() -> None:
    # numba's compiler lock must not be inherited held by the background thread (a load from
    # the cache, or a compilation after a child failed): take it for the fork
    thread = background._thread
    lock = compat.compiler_lock()
    if thread is not None and thread.is_alive() and lock is not None:
        lock.acquire()
        _held_for_fork.append(lock)


def _after_fork_in_parent() -> None:
    while _held_for_fork:
        _held_for_fork.pop().release()


def _in_child() -> None:
    # the child has none of the parent's threads: it starts with an idle background compiler
    global background
    old, background = background, _Background()
    if old.child is not None and old.child.stdin is not None:
        # the parent's pipe to its child compiler: this copy must not keep its stream open
        with contextlib.suppress(OSError, ValueError):
            old.child.stdin.close()
    _after_fork_in_parent()  # (the forking thread took the lock: this thread owns its copy)


atexit.register(_at_exit)
if hasattr(os, "register_at_fork"):
    os.register_at_fork(before=_before_fork, after_in_parent=_after_fork_in_parent, after_in_child=_in_child)


# ---------------------------------------------------------------------------------------------
# Routing a call without machine code
# ---------------------------------------------------------------------------------------------


class _Miss(Exception):
    """Raised from a cache lookup that found nothing, to run the twin instead of compiling."""


_probe = threading.local()


def probing(disp: Any) -> bool:
    """Whether a cache miss of ``disp`` should raise :class:`_Miss` (its lookup was started by
    :func:`route` in this thread)."""
    return getattr(_probe, "disp", None) is disp


@contextlib.contextmanager
def _probe_for(disp: Any) -> Iterator[None]:
    before = getattr(_probe, "disp", None)
    _probe.disp = disp
    try:
        yield
    finally:
        _probe.disp = before


def raise_miss() -> None:
    """Called by the cache lookup of a probed dispatcher when the cache lacks the signature."""
    _probe.disp = None  # the callees' lookups inside a compilation are never probed
    raise _Miss


def _snapshot(value: Any) -> Any:
    """What a twin may change of an argument: arrays, generators' states, inside tuples and
    lists (numba's typed lists of generators: the refill's streams)."""
    if isinstance(value, np.ndarray):
        return value.copy()
    if isinstance(value, tuple | list | TypedList):
        return [_snapshot(v) for v in value]
    if isinstance(value, np.random.Generator):
        return copy.deepcopy(value.bit_generator.state)
    return None


def _restore(value: Any, saved: Any) -> None:
    if isinstance(value, np.ndarray):
        if value.flags.writeable:
            value[...] = saved
    elif isinstance(value, tuple | list | TypedList):
        for v, s in zip(value, saved):
            _restore(v, s)
    elif isinstance(value, np.random.Generator):
        value.bit_generator.state = saved


def _guarded(disp: Any, orig: Callable[..., Any], sig: tuple[Any, ...]) -> Callable[..., Any]:
    tw = twin(disp)

    def run(*args: Any) -> Any:
        saved = [_snapshot(a) for a in args]
        try:
            with np.errstate(all="ignore"):  # numba's error_model="numpy" warns of nothing
                return tw(*args)
        except Exception:
            for a, s in zip(args, saved):
                _restore(a, s)
            background.submit(disp, sig)
            background.wait()
            if disp.overloads.get(sig) is None:
                return orig(*args)(*args)
            return disp.overloads[sig].entry_point(*args)

    return run


def _loaded(disp: Any, orig: Callable[..., Any], args: tuple[Any, ...]) -> Any:
    """``orig(*args)``'s machine code when the cache holds it, ``None`` when a compilation
    would start (the lookup raises :class:`_Miss` instead)."""
    try:
        with _probe_for(disp):
            return orig(*args)
    except _Miss:
        return None


def route(disp: Any, orig: Callable[..., Any], interpret: bool) -> Callable[..., Any]:
    """``disp``'s ``_compile_for_args``: what numba calls when no machine code matches the
    arguments. It returns the callable numba then calls with them: the machine code (loaded
    or compiled) or the twin (see the module docstring)."""

    def compile_for_args(*args: Any, **kws: Any) -> Any:
        mode = interpret_mode()
        if (
            mode == "off"
            or kws
            or background.in_worker()
            or background.failed(disp)
            or getattr(_probe, "disp", None) is not None
        ):
            return orig(*args, **kws)
        if not interpret:  # a whole episode: compile here, with a child on the helpers
            if mode == "auto" and _child_cache() is not None:
                entry = _loaded(disp, orig, args)
                if entry is not None:
                    return entry
                _start_helpers()
            return orig(*args)
        sig = tuple(disp.typeof_pyval(a) for a in args)
        if mode == "only":
            return _guarded(disp, orig, sig)
        if _child_cache() is None:
            # no child can compile for this process, and a compiling thread would share the
            # GIL with the twins (4x slower in a test: 223 s against 53 s): wait for it here
            return orig(*args)
        entry = None if background.busy else _loaded(disp, orig, args)
        if entry is not None:
            return entry
        background.submit(disp, sig)
        return _guarded(disp, orig, sig)

    return compile_for_args
