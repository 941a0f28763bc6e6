"""``mas-rukf warmup``: compile the kernels into the cache (for container images), or show where it is."""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["WarmupArgs", "run_warmup"]


@dataclass(frozen=True)
class WarmupArgs:
    info: bool = field(
        default=False, metadata={"help": "only print where the compiled kernels are cached; compile nothing"}
    )
    jobs: int | None = field(
        default=None,
        metadata={
            "help": "compile in worker processes side by side (1: all in this process; 2 or more: two "
            "workers, the stages split between them); "
            "default 2 where the machine has two or more cores, else 1"
        },
    )
    verbose: bool = field(
        default=False,
        metadata={"help": "also a line as each stage starts and one per signature as it compiles"},
    )
    cache_dir: str | None = field(
        default=None,
        metadata={
            "help": "fill (or show, with --info) this cache folder instead of the usual location: one "
            "that a container image or a cluster's workers share read-only (MAS_RUKF_CACHE_DIR=DIR)"
        },
    )


def _describe(loc: dict) -> str:
    if loc["path"] is None:
        why = "MAS_RUKF_CACHE_DIR=off" if loc["source"] == "off" else "no usable directory"
        return f"no cache ({why}): every process compiles the kernels again"
    mode = "writable" if loc["writable"] else "read-only (prebuilt; new signatures stay in memory)"
    return f"{loc['path']} (from {loc['source']}, {mode})"


def _cache_dir_problem(folder: str, info: bool) -> str | None:
    """Why ``folder`` must not be filled (or, with ``info``, shown) as a cache, or None; creates
    it (mode 0755) when it and its parents pass."""
    import os

    from mas_rukf_env.core._jit import ENV_VAR, chain_problem, choose, env_key

    existing = folder
    while not os.path.exists(existing):
        existing = os.path.dirname(existing)
    # the folder, or its first existing parent, and every parent: another user able to write one
    # could swap the cache for theirs (its pickles run as whoever loads it)
    why = chain_problem(existing)
    if why is not None:
        return f"refused: {why}; its pickles could run another user's code (chmod go-w, or another folder)"
    loc = choose([(ENV_VAR, folder)], env_key())
    if loc.path is None:
        return f"not usable as a cache: {loc.tried[-1][2] if loc.tried else loc.source}"
    if not loc.writable and not info:
        return "read-only: warmup could save nothing there (a prebuilt cache is used as it is)"
    return None


def _in_cache_dir(args: WarmupArgs) -> dict:
    """Run ``mas-rukf warmup`` in a child process whose ``MAS_RUKF_CACHE_DIR`` is ``args.cache_dir``
    (the cache location is fixed when the package's compiled functions are defined, at import),
    isolated from the current folder (:mod:`mas_rukf_env._child`). A folder another user owns or
    can write, or one that cannot hold a cache, is refused before anything runs."""
    import json
    import os
    import subprocess

    from mas_rukf_env import _child

    folder = os.path.abspath(os.path.expanduser(str(args.cache_dir)))
    if os.path.exists(folder) and not os.path.isdir(folder):
        raise ValueError(f"--cache-dir {args.cache_dir}: is a file, not a folder")
    why = _cache_dir_problem(folder, bool(args.info))
    if why is not None:
        raise ValueError(f"--cache-dir {args.cache_dir}: {why}")
    request = json.dumps({"info": bool(args.info), "jobs": args.jobs, "verbose": bool(args.verbose)})
    env = {**os.environ, "MAS_RUKF_CACHE_DIR": folder}
    proc = subprocess.run(
        _child.command("mas_rukf_env.train.warmup_cmd", request),
        env=env,
        cwd=_child.child_cwd(),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        text=True,
    )
    lines = proc.stdout.rstrip("\n").splitlines()
    print("\n".join(lines[:-2]), flush=True)
    if proc.returncode != 0:
        raise ValueError(f"--cache-dir {args.cache_dir}: warmup failed (exit status {proc.returncode})")
    out: dict = json.loads(lines[-1])
    # (the child's path is the real one: symbolic links in ``folder`` resolved)
    if out["path"] is None or not str(out["path"]).startswith(os.path.realpath(folder)):
        raise ValueError(f"--cache-dir {args.cache_dir}: not usable as a cache (see the warning above)")
    return out


def _child_main(request: str) -> int:
    """The child of ``--cache-dir``: ``run_warmup`` of the JSON ``request``, then a blank line
    and a JSON line with the location it used."""
    import json

    req = json.loads(request)
    out = run_warmup(WarmupArgs(info=bool(req["info"]), jobs=req["jobs"], verbose=bool(req.get("verbose"))))
    print("\n" + json.dumps({k: out[k] for k in ("path", "source", "writable")}), flush=True)
    return 0


def run_warmup(args: WarmupArgs) -> dict:
    import dataclasses

    if args.cache_dir is not None:
        return _in_cache_dir(args)

    from mas_rukf_env.core._jit import cache_info

    if args.info:
        loc = dataclasses.asdict(cache_info())
        print(f"numba cache: {_describe(loc)}")
        for source, path, why in loc["tried"]:
            print(f"  skipped {source} {path}: {why}")
        return loc
    import os
    import sys

    from mas_rukf_env.warmup import warmup

    jobs = args.jobs if args.jobs is not None else (2 if (os.cpu_count() or 1) >= 2 else 1)
    if jobs < 1:
        raise ValueError(f"--jobs {jobs}: must be at least 1")
    loc = dataclasses.asdict(cache_info())
    print(f"numba cache: {_describe(loc)}", flush=True)
    out = warmup(
        progress=lambda line: print(line, file=sys.stderr, flush=True), jobs=jobs, verbose=args.verbose
    )
    for source, path, why in out["tried"]:
        print(f"  skipped {source} {path}: {why}")
    print(
        f"warmed up in {out['seconds']:.1f} s: {out['compiled']} signatures compiled, "
        f"{out['loaded']} loaded from the cache"
    )
    return out


if __name__ == "__main__":
    import sys

    raise SystemExit(_child_main(sys.argv[1]))
