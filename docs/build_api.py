"""Build the API reference (HTML, from the docstrings) with pdoc: ``make docs``.

Writes ``build/api/index.html`` (or ``--out``) for every module of ``mas_rukf_env`` and exits
with status 1 if pdoc or any import during the build emitted a warning (CI runs it through
``make test``). Docstrings are reStructuredText roles (``:func:``) with Markdown sections; pdoc
converts the roles, and :func:`rst_literals` the two reST forms it leaves as they are (literal
blocks after ``::`` and double-backtick spans that wrap a line). The template in ``docs/api/``
lists every documented child module in the sidebar and all modules on the top page.
"""

from __future__ import annotations

import argparse
import ast
import pkgutil
import re
import sys
import warnings
from collections.abc import Mapping
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TEMPLATES = Path(__file__).resolve().parent / "api"

_FENCE = re.compile(r"^\s*(```|~~~)")
_WRAPPED_LITERAL = re.compile(r"``(?=\S)((?:(?!\n[ \t]*\n).)+?)(?<=\S)``", re.DOTALL)


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip())


def _literal_block(lines: list[str], start: int, base: int) -> tuple[list[str], int]:
    """The reST literal block after an ``::`` line at indentation ``base``: from ``start`` on,
    the lines that are blank or indented deeper, less the blank ones at either end. Returns
    them and the index of the line after the last of them."""
    end = start
    while end < len(lines) and (not lines[end].strip() or _indent(lines[end]) > base):
        end += 1
    while end > start and not lines[end - 1].strip():
        end -= 1
    first = start
    while first < end and not lines[first].strip():
        first += 1
    return lines[first:end], end


def rst_literals(docstring: str) -> str:
    """Markdown for the reST forms pdoc passes through unchanged.

    A paragraph ending in ``::`` followed by an indented block becomes the paragraph ending in
    ``:`` (or nothing, for a lone ``::``) and a fenced code block, marked Python where the block
    parses as Python; pdoc would keep the ``::`` and leave the block to Markdown's indentation
    rule. A double-backtick span that wraps a line is joined onto one line, since Markdown code
    spans here do not cross a newline. Text inside fenced blocks is left alone."""
    lines = docstring.split("\n")
    out: list[str] = []
    i = 0
    in_fence = False
    while i < len(lines):
        line = lines[i]
        if _FENCE.match(line):
            in_fence = not in_fence
        stripped = line.rstrip()
        if in_fence or not stripped.endswith("::") or stripped.endswith(":::"):
            out.append(line)
            i += 1
            continue
        base = _indent(line)
        block, after = _literal_block(lines, i + 1, base)
        if not block or (i + 1 < len(lines) and lines[i + 1].strip()):
            out.append(line)  # no blank line then indented block: not a literal block
            i += 1
            continue
        head = stripped[:-2].rstrip()
        if head and not stripped[:-2].endswith(" "):
            head += ":"
        if head.strip():
            out += [head, ""]
        code = [ln[base:] for ln in block]
        deeper = min(_indent(ln) for ln in code if ln.strip())
        code = [ln[deeper:] for ln in code]
        pad = " " * base
        out += [pad + "```" + _language(code)] + [pad + ln if ln else "" for ln in code] + [pad + "```"]
        i = after
    text = "\n".join(out)
    parts = re.split(r"(^[ \t]*```.*?^[ \t]*```[ \t]*$)", text, flags=re.DOTALL | re.MULTILINE)
    for k in range(0, len(parts), 2):  # the even parts lie outside fenced blocks
        parts[k] = _WRAPPED_LITERAL.sub(lambda m: "``" + " ".join(m.group(1).split()) + "``", parts[k])
    return "".join(parts)


def _language(code: list[str]) -> str:
    try:
        ast.parse("\n".join(code))
    except SyntaxError:
        return ""
    return "python"


def summary(docstring: str) -> str:
    """The first paragraph of a docstring (the module index on the top page)."""
    return docstring.strip().split("\n\n", 1)[0]


def documented_children(name: str, all_modules: Mapping[str, object]) -> list[object]:
    """The public modules of this build whose parent is ``name``: subpackages first, then
    modules, each alphabetically."""
    children = [
        (not getattr(mod, "is_package", False), full, mod)
        for full, mod in all_modules.items()
        if full.rpartition(".")[0] == name and not is_private_name(full)
    ]
    return [mod for *_, mod in sorted(children, key=lambda c: c[:2])]


def is_private_name(name: str) -> bool:
    """Whether any part of the dotted module name starts with an underscore."""
    return any(part.startswith("_") for part in name.split("."))


def modules(package: str = "mas_rukf_env") -> list[str]:
    """The module specifications for pdoc: the package and its subpackages (including
    ``mas_rukf_env.agents`` and ``.train``, which a checkout keeps outside the package folder),
    plus every module whose parent package defines ``__all__`` (pdoc then documents the listed
    names only and does not descend into that parent's submodules itself), less the
    deprecated :func:`aliases`."""
    import importlib

    from mas_rukf_env._source_tree import SUBPACKAGES

    names = [package] + [f"{package}.{sub}" for sub in SUBPACKAGES]
    for top in list(names):
        pkg = importlib.import_module(top)
        for info in pkgutil.walk_packages(pkg.__path__, prefix=top + "."):
            parent_name, _, short = info.name.rpartition(".")
            parent = importlib.import_module(parent_name)
            listed = getattr(parent, "__all__", None)
            if short.startswith("_") or listed is None or short in listed or info.name in names:
                continue  # private, reached by pdoc's own descent, or already named
            if parent_name in names:
                names.append(info.name)
    return names + [f"!{re.escape(name)}$" for name in aliases(package)]


def aliases(package: str = "mas_rukf_env") -> list[str]:
    """The deprecated old paths of the modules that moved into a wing of ``train/``
    (``mas_rukf_env.train._moved``): each is the moved module under its old name, so the
    reference leaves them out (``!`` specifications; importing one would also warn)."""
    import importlib

    moved = importlib.import_module(f"{package}.train._moved").MOVED
    return [f"{package}.train.{old}" for old in moved]


def configure() -> None:
    """pdoc's options for this package: reST docstrings, sources shown, the template in
    ``docs/api/`` with the filters and helpers it calls."""
    import pdoc.render

    pdoc.render.configure(docformat="restructuredtext", show_source=True, template_directory=TEMPLATES)
    pdoc.render.env.filters.update(rst_literals=rst_literals, summary=summary)
    pdoc.render.env.globals.update(documented_children=documented_children, is_private_name=is_private_name)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default=str(ROOT / "build" / "api"), help="output folder")
    args = ap.parse_args(argv)
    import pdoc

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        names = modules()
        configure()
        pdoc.pdoc(*names, output_directory=Path(args.out))
    for w in caught:
        print(f"warning: {w.category.__name__}: {w.message} ({w.filename}:{w.lineno})", file=sys.stderr)
    n = sum(not name.startswith("!") for name in names)
    print(f"API reference: {n} modules -> {Path(args.out) / 'index.html'}; {len(caught)} warnings")
    return 1 if caught else 0


if __name__ == "__main__":
    sys.exit(main())
