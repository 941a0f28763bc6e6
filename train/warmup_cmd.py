"""``mas-rukf warmup``: compile the kernels into the cache (for container images), or show where it is."""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["WarmupArgs", "run_warmup"]


@dataclass(frozen=True)
class WarmupArgs:
    info: bool = field(
        default=False, metadata={"help": "only print where the compiled kernels are cached; compile nothing"}
    )


def _describe(loc: dict) -> str:
    if loc["path"] is None:
        why = "MAS_RUKF_CACHE_DIR=off" if loc["source"] == "off" else "no usable directory"
        return f"no cache ({why}): every process compiles the kernels again"
    mode = "writable" if loc["writable"] else "read-only (prebuilt; new signatures stay in memory)"
    return f"{loc['path']} (from {loc['source']}, {mode})"


def run_warmup(args: WarmupArgs) -> dict:
    import dataclasses

    from mas_rukf_env.core._jit import cache_info

    if args.info:
        loc = dataclasses.asdict(cache_info())
        print(f"numba cache: {_describe(loc)}")
        for source, path, why in loc["tried"]:
            print(f"  skipped {source} {path}: {why}")
        return loc
    import sys

    from mas_rukf_env.warmup import warmup

    loc = dataclasses.asdict(cache_info())
    print(f"numba cache: {_describe(loc)}", flush=True)
    out = warmup(progress=lambda line: print(line, file=sys.stderr, flush=True))
    for source, path, why in out["tried"]:
        print(f"  skipped {source} {path}: {why}")
    print(
        f"warmed up in {out['seconds']:.1f} s: {out['compiled']} signatures compiled, "
        f"{out['loaded']} loaded from the cache"
    )
    return out
