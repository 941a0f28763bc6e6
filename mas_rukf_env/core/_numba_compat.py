"""Every use the package makes of numba's private names, in one place.

numba promises nothing about the names below; a release may rename any of them. So the package
uses them only through this module, each checked against the numba releases of
:data:`TESTED` (``tools/numba_smoke.sh`` installs the oldest and the newest of the range into
throwaway venvs and runs an import, a ``simulate``, an env step, a cache save and a load. On
2026-12-25: 0.68.1 is the development venv's numba (the test suite); on 0.59.1 (numpy 1.26)
the import and a cold ``simulate`` ran. The two releases' ``caching.Cache`` and
``caching.IndexDataCacheFile`` are the same source line for line, and every other name below
is defined in both):

=====================================================  =================  =======================
private name                                           used for           checked (numba)
=====================================================  =================  =======================
``numba.core.caching._CacheLocator`` (base class)      the cache folder   0.59.1, 0.68.1
``caching.FunctionCache._impl_class``                  our locator        0.59.1, 0.68.1
``caching.CacheImpl._locator_classes``                 our locator        0.59.1, 0.68.1
``caching.Cache._cache_path``, ``._impl.filename_base``,
``._impl.locator``, ``._cache_file``                   our cache file     0.59.1, 0.68.1
``caching.IndexDataCacheFile._open_for_write``,
``._cache_path``, ``.save``                            0644 files, lock   0.59.1, 0.68.1
``Cache.load_overload`` / ``save_overload`` (overridden
and wrapped per dispatcher)                            trust, misses      0.59.1, 0.68.1
``Dispatcher._cache``                                  our cache          0.59.1, 0.68.1
=====================================================  =================  =======================

A numba outside :data:`TESTED`, or one that lacks any of these names, is not an import error:
:data:`ENABLED` is ``False``, one ``RuntimeWarning`` says so, and the package compiles with plain
``numba.njit`` (no cache of its own: every process compiles again). (Until 2026-12-25 the
package also started numba's OpenMP pool through ``numba.np.ufunc.parallel._launch_threads``
with spin settings of its own; it runs nothing on that pool now, ``core/threads.py``.)
"""

from __future__ import annotations

import contextlib
import os
import re
import threading
import uuid
import warnings
from collections.abc import Callable, Iterator
from typing import Any, BinaryIO

import numba

__all__ = [
    "ENABLED",
    "PROBLEM",
    "TESTED",
    "LazyCache",
    "function_cache_class",
    "has_cache",
    "set_cache",
    "version_problem",
    "wrap_load_overload",
]

TESTED = ((0, 59), (0, 68))
"""The numba releases (major, minor; inclusive) whose private names this module was checked
against: the ``numba`` pin of ``pyproject.toml`` is the same range."""

VERSION_VAR = "MAS_RUKF_NUMBA_VERSION"  # (tests only: pretend another numba version)


def _minor(version: str) -> tuple[int, int] | None:
    m = re.match(r"(\d+)\.(\d+)", version)
    return (int(m.group(1)), int(m.group(2))) if m else None


def version_problem(version: str | None = None) -> str | None:
    """Why numba ``version`` (numba's own by default) is outside :data:`TESTED`, or None."""
    version = version or os.environ.get(VERSION_VAR) or numba.__version__
    got = _minor(version)
    lo, hi = TESTED
    if got is None or not lo <= got <= hi:
        return f"numba {version} is outside the tested range {lo[0]}.{lo[1]}-{hi[0]}.{hi[1]}"
    return None


def _missing() -> str | None:
    """The first private name of the module docstring this numba lacks, or None."""
    try:
        from numba.core import caching
    except ImportError as e:
        return f"numba lacks a module ({e})"
    need = [
        (caching, "_CacheLocator"),
        (caching.FunctionCache, "_impl_class"),
        (caching.CacheImpl, "_locator_classes"),
        (caching.IndexDataCacheFile, "_open_for_write"),
        (caching.Cache, "load_overload"),
        (caching.Cache, "save_overload"),
    ]
    for obj, name in need:
        if not hasattr(obj, name):
            return f"numba {numba.__version__} has no {getattr(obj, '__name__', type(obj).__name__)}.{name}"
    return None


PROBLEM = version_problem() or _missing()
"""Why the package does not use numba's private names here, or None (it does)."""
ENABLED = PROBLEM is None
"""Whether the package's own cache is on (:data:`PROBLEM`)."""

if not ENABLED:
    warnings.warn(
        f"mas_rukf_env: {PROBLEM}: compiling with plain numba (no cache of the package's own: "
        "every process compiles the kernels again, 30-60 s); install a tested "
        f"numba: pip install 'numba>={TESTED[0][0]}.{TESTED[0][1]},<{TESTED[1][0]}.{TESTED[1][1] + 1}'",
        RuntimeWarning,
        stacklevel=2,
    )


# ---------------------------------------------------------------------------------------------
# The cache: numba's classes with our locator, file modes, lock and trust check
# ---------------------------------------------------------------------------------------------


def function_cache_class(
    locate: Callable[[Callable[..., Any]], tuple[str, str] | None],
    save_lock: Callable[[str], contextlib.AbstractContextManager[None]],
    may_use: Callable[[str], bool],
    save_failed: Callable[[str, OSError], None],
) -> type:
    """A ``numba.core.caching.FunctionCache`` subclass that caches in ``locate(py_func)``'s
    ``(folder, key)`` (the key stamps the index and names the files), writes its files mode 0644 less the umask
    under ``save_lock(folder)``, loads and saves only while ``may_use(folder)`` and reports a
    failed save to ``save_failed`` (then keeps the machine code in memory). Only when
    :data:`ENABLED`."""
    from numba.core import caching

    class Locator(caching._CacheLocator):
        def __init__(self, py_func: Callable[..., Any], path: str, key: str) -> None:
            self._py_file = py_func.__code__.co_filename  # numba's "cannot cache" warning names it
            self._path = path
            self._key = key

        def get_cache_path(self) -> str:
            return self._path

        def get_source_stamp(self) -> str:
            return self._key

        def get_disambiguator(self) -> str:
            # the function's own key, not numba's line number: an edit above a function moves
            # it down without changing its machine code (the files of each key stay apart)
            return self._key[:16]

        @classmethod
        def from_function(cls, py_func: Callable[..., Any], py_file: str) -> Any:
            found = locate(py_func)
            return None if found is None else cls(py_func, *found)

    impl_base: Any = caching.FunctionCache._impl_class  # (CompileResultCacheImpl, renamed across versions)

    class Impl(impl_base):
        _locator_classes = [Locator]  # noqa: RUF012  (numba's class attribute)

    class CacheFile(caching.IndexDataCacheFile):
        def save(self, key: Any, data: Any) -> None:
            with save_lock(self._cache_path):
                super().save(key, data)

        @contextlib.contextmanager
        def _open_for_write(self, filepath: str) -> Iterator[BinaryIO]:
            tmpname = f"{filepath}.tmp.{uuid.uuid4().hex[:16]}"
            try:
                flags = (
                    os.O_WRONLY
                    | os.O_CREAT
                    | os.O_EXCL
                    | getattr(os, "O_NOFOLLOW", 0)
                    | getattr(os, "O_BINARY", 0)
                )
                with os.fdopen(os.open(tmpname, flags, 0o644), "wb") as f:
                    yield f
                os.replace(tmpname, filepath)
            except Exception:
                with contextlib.suppress(OSError):
                    os.unlink(tmpname)
                raise

    class FunctionCache(caching.FunctionCache):
        _impl_class = Impl
        cache_file_class = CacheFile

        def __init__(self, py_func: Callable[..., Any]) -> None:
            super().__init__(py_func)
            self._cache_file = CacheFile(
                cache_path=self._cache_path,
                filename_base=self._impl.filename_base,
                source_stamp=self._impl.locator.get_source_stamp(),
            )

        def load_overload(self, sig: Any, target_context: Any) -> Any:
            if not may_use(self._cache_path):
                return None  # (compiled in memory: the folder could hold another user's pickles)
            return super().load_overload(sig, target_context)

        def save_overload(self, sig: Any, data: Any) -> None:
            if not may_use(self._cache_path):
                return
            try:
                super().save_overload(sig, data)
            except OSError as e:
                save_failed(self._cache_path, e)

    return FunctionCache


class LazyCache:
    """Stands in for a dispatcher's numba cache until its first lookup, then builds it with
    ``make()`` (the function's key needs every callee defined: see ``_jit.function_key``)."""

    def __init__(self, make: Callable[[], Any]) -> None:
        self._make = make
        self._real: Any = None
        self._lock = threading.Lock()

    def real(self) -> Any:
        if self._real is None:
            with self._lock:
                if self._real is None:
                    self._real = self._make()
        return self._real

    def load_overload(self, sig: Any, target_context: Any) -> Any:
        return self.real().load_overload(sig, target_context)

    def save_overload(self, sig: Any, data: Any) -> None:
        self.real().save_overload(sig, data)

    def __getattr__(self, name: str) -> Any:  # anything else numba asks of its cache
        return getattr(self.real(), name)


def set_cache(disp: Any, cache: Any) -> None:
    """Make dispatcher ``disp`` load and save through ``cache``."""
    disp._cache = cache


def has_cache(disp: Any, cls: type) -> bool:
    """Whether ``disp`` caches through an instance of ``cls`` (or a :class:`LazyCache` of one)."""
    cache = getattr(disp, "_cache", None)
    return isinstance(cache, LazyCache) or isinstance(cache, cls)


def wrap_load_overload(disp: Any, wrap: Callable[[Callable[..., Any]], Callable[..., Any]]) -> None:
    """Replace ``disp``'s cache lookup ``load_overload(sig, target_context)`` by ``wrap(it)``."""
    cache = disp._cache
    cache.load_overload = wrap(cache.load_overload)
