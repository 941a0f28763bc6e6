"""The reference results: the baselines' and the shipped learners' per-episode rows, the scan,
and their metadata, read from the package and written only where the user says.

A reference folder holds ``rows.csv.gz`` (one row per tuner, training seed, task, condition and
episode: :data:`~.tasks.ROW_FIELDS`), ``scan.csv.gz`` (every fixed cell on the scan's training
episodes, with per-window RMSE) and ``meta.json`` (the seeds, the best cells, the clock
schedules, the stability of the best cell, and the SHA-256 of both CSV files, so that a folder
whose files do not belong together is refused). The shipped one is :data:`REFERENCE`, inside
the installed package: ``mas-rukf benchmark --update-reference`` never writes it, but
:func:`user_reference` (or ``--reference DIR``). Writes take the folder's lock, write every
file to a temporary name and rename them into place, metadata last.
"""

from __future__ import annotations

import csv
import gzip
import hashlib
import io
import json
import os
import shutil
from typing import Any

from mas_rukf_env.atomic import FolderLock, atomic_json

from .tasks import ROW_FIELDS

__all__ = [
    "REFERENCE",
    "SCAN_FIELDS",
    "is_installed_reference",
    "load_reference",
    "merge_rows",
    "user_reference",
    "write_reference",
]

_HERE = os.path.dirname(os.path.abspath(__file__))
REFERENCE = os.path.join(os.path.dirname(os.path.dirname(_HERE)), "data", "benchmark")
if not os.path.isdir(REFERENCE):  # a source checkout: train/ beside mas_rukf_env/
    REFERENCE = os.path.join(os.path.dirname(os.path.dirname(_HERE)), "mas_rukf_env", "data", "benchmark")
SCAN_FIELDS = ("task", "seed", "cell", "rmse", "survived", "t_div")
_INT = ("seed", "train_seed")
_STR = ("task", "condition", "tuner", "family")


def user_reference() -> str:
    """Where ``--update-reference`` writes without ``--reference``: ``$MAS_RUKF_REFERENCE``, else
    ``$XDG_DATA_HOME/mas-rukf-env/benchmark`` (``~/.local/share/...``)."""
    env = os.environ.get("MAS_RUKF_REFERENCE")
    if env:
        return os.path.abspath(os.path.expanduser(env))
    base = os.environ.get("XDG_DATA_HOME") or os.path.join(os.path.expanduser("~"), ".local", "share")
    return os.path.join(base, "mas-rukf-env", "benchmark")


def is_installed_reference(folder: str) -> bool:
    """Whether ``folder`` is the reference shipped inside the package."""
    return os.path.realpath(folder) == os.path.realpath(REFERENCE)


def _read_csv(path: str) -> list[dict[str, str]]:
    with gzip.open(path, "rt", newline="") as f:
        return list(csv.DictReader(f))


def _typed(r: dict[str, str], path: str) -> dict[str, Any]:
    missing = [k for k in ROW_FIELDS if k not in r]
    if missing:
        raise ValueError(
            f"{path}: a row without {missing} (a v1 reference? rebuild it with --build-reference)"
        )
    out: dict[str, Any] = {k: r[k] for k in _STR}
    for k in _INT:
        out[k] = int(r[k])
    for k in ("rmse", "rmse_event", "survived", "t_div"):
        out[k] = float(r[k])
    return out


def _scan_typed(r: dict[str, str]) -> dict[str, Any]:
    i, j = (int(v) for v in r["cell"].split(","))
    out: dict[str, Any] = {"task": r["task"], "seed": int(r["seed"]), "cell": (i, j)}
    for k, v in r.items():
        if k not in ("task", "seed", "cell"):
            out[k] = float(v)
    return out


def _sha(path: str) -> str:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def load_reference(folder: str = REFERENCE) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """``(rows, meta)`` of a reference folder, ``meta["scan"]`` the scan's rows; empty if the
    folder has no rows. Files that do not match the metadata's checksums are refused."""
    path = os.path.join(folder, "rows.csv.gz")
    if not os.path.exists(path):
        return [], {}
    meta_path = os.path.join(folder, "meta.json")
    with open(meta_path) as f:
        meta = json.load(f)
    scan_path = os.path.join(folder, "scan.csv.gz")
    for name, p in (("rows", path), ("scan", scan_path)):
        want = meta.get("sha256", {}).get(name)
        if want is not None and os.path.exists(p) and _sha(p) != want:
            raise ValueError(
                f"{p}: does not match {meta_path} (SHA-256 differs): the folder's files were not "
                "written together; rebuild it or restore it"
            )
    rows = [_typed(r, path) for r in _read_csv(path)]
    meta["scan"] = [_scan_typed(r) for r in _read_csv(scan_path)] if os.path.exists(scan_path) else []
    return rows, meta


def _csv_bytes(rows: list[dict[str, Any]], fields: tuple[str, ...]) -> bytes:
    """Rows as gzipped CSV, 6 significant digits, byte-stable (no timestamp in the header)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n", extrasaction="ignore")
    w.writeheader()
    for r in rows:
        out = {}
        for k in fields:
            v = r[k]
            if k == "cell":
                v = f"{v[0]},{v[1]}"
            out[k] = f"{v:.6g}" if isinstance(v, float) else v
        w.writerow(out)
    raw = io.BytesIO()
    with gzip.GzipFile(filename="", fileobj=raw, mode="wb", mtime=0) as g:
        g.write(buf.getvalue().encode())
    return raw.getvalue()


def write_reference(
    folder: str, rows: list[dict[str, Any]], scan: list[dict[str, Any]], meta: dict[str, Any]
) -> None:
    """Write a reference folder (module docstring): locked, each file atomically, the metadata
    (with both files' checksums) last. The installed package's folder is refused."""
    if is_installed_reference(folder) and not os.environ.get("MAS_RUKF_WRITE_SHIPPED_REFERENCE"):
        raise ValueError(
            f"{folder}: the reference shipped inside the package; write a copy with --reference DIR "
            "(maintainers regenerating it set MAS_RUKF_WRITE_SHIPPED_REFERENCE=1)"
        )
    os.makedirs(folder, exist_ok=True)
    win = sorted({k for r in scan for k in r if k.startswith("win_")}, key=lambda k: int(k[4:]))
    with FolderLock(folder, ".reference.lock", "benchmark reference"):
        sha = {}
        for name, data in (
            ("rows", _csv_bytes(rows, ROW_FIELDS)),
            ("scan", _csv_bytes(scan, (*SCAN_FIELDS, *win))),
        ):
            final = os.path.join(folder, f"{name}.csv.gz")
            tmp = f"{final}.tmp.{os.getpid()}"
            with open(tmp, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, final)
            sha[name] = hashlib.sha256(data).hexdigest()
        atomic_json(
            os.path.join(folder, "meta.json"),
            {**{k: v for k, v in meta.items() if k != "scan"}, "sha256": sha},
        )


def seed_user_reference(folder: str, source: str = REFERENCE) -> None:
    """Start ``folder`` as a copy of ``source``'s files when it has none."""
    if os.path.exists(os.path.join(folder, "rows.csv.gz")) or not os.path.isdir(source):
        return
    os.makedirs(folder, exist_ok=True)
    for name in ("rows.csv.gz", "scan.csv.gz", "meta.json"):
        p = os.path.join(source, name)
        if os.path.exists(p):
            shutil.copyfile(p, os.path.join(folder, name))


def merge_rows(old: list[dict[str, Any]], new: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """``old`` with the episodes that ``new`` has (same tuner, training seed, task, condition and
    seed) replaced by ``new``'s; every other episode of ``old`` is kept."""

    def key(r: dict[str, Any]) -> tuple[Any, ...]:
        return (r["tuner"], r["task"], r["train_seed"], r["condition"], r["seed"])

    replaced = {key(r) for r in new}
    kept = [r for r in old if key(r) not in replaced]
    return sorted(
        kept + new, key=lambda r: (r["task"], r["tuner"], r["train_seed"], r["condition"], r["seed"])
    )
