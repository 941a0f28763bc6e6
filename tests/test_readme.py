"""The README: every Python snippet runs as written, every link names a file of the repository, and
the first screen is what a researcher needs (what it is, the paper, install, a step of the env)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
SNIPPETS = re.findall(r"^```python\n(.*?)^```$", README, flags=re.S | re.M)
# The SB3 snippet trains 20k timesteps (~1 min on a busy core); the default run takes one rollout.
_LONG, _SHORT = "total_timesteps=20_000", "total_timesteps=1"


def _ids() -> list[str]:
    """Each snippet by the heading above it (and its place under that heading)."""
    ids: list[str] = []
    for m in re.finditer(r"^```python\n", README, flags=re.M):
        heading = re.findall(r"^#+ (.*)$", README[: m.start()], flags=re.M)[-1]
        name = re.sub(r"\W+", "-", heading.split("(")[0].split(":")[0]).strip("-").lower()
        ids.append(f"{name}-{sum(i.startswith(name) for i in ids)}")
    return ids


def _run(code: str, tmp_path: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "NUMBA_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600
    )


def test_the_readme_has_its_snippets():
    assert len(SNIPPETS) >= 5
    assert sum(_LONG in s for s in SNIPPETS) == 1


@pytest.mark.parametrize("code", SNIPPETS, ids=_ids())
def test_readme_snippet_runs(code, tmp_path):
    """Each snippet in a fresh process of its own (in a temporary folder: it writes nothing here)."""
    out = _run(code.replace(_LONG, _SHORT), tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]


@pytest.mark.slow
def test_readme_sb3_snippet_trains_what_it_says(tmp_path):
    (code,) = [s for s in SNIPPETS if _LONG in s]
    out = _run(code, tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "48 sub-envs" in out.stdout and "24576 timesteps" in out.stdout


def test_readme_links_name_files_of_the_repository():
    links = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", README)
    local = [ln for ln in links if not re.match(r"[a-z]+://", ln)]
    assert local, "no relative links found"
    assert not [ln for ln in local if not (ROOT / ln).exists()]
    assert "../" not in README and "/work/" not in README  # nothing outside the repository


def test_readme_first_screen_cites_installs_and_steps_the_env():
    """Before the measured results: the paper (BibTeX), CITATION.cff, pip install, a PettingZoo,
    Gymnasium (also by the module-prefixed id) and SB3 example, the guide, then the benchmark."""
    head = README[: README.index("## What the paper claims, and what we measured")]
    for needle in (
        "@article{",
        "CITATION.cff",
        'pip install "mas-rukf-env[rl,plots]"',
        "./setup.sh",
        "mre.parallel_env(",
        'gym.make("mas_rukf_env:mas_rukf_env/CovarianceTuning-v0"',
        "make_sb3_env(",
        "## Which action mode, reward and preset",
    ):
        assert needle in head, needle
    headings = re.findall(r"^## .*$", README, flags=re.M)
    guide = headings.index("## Which action mode, reward and preset")
    assert headings[guide + 1] == "## Benchmark"
    assert README.index("## Install") < README.index("mre.parallel_env(")
    assert README[: README.index("mre.parallel_env(")].count("\n") < 80  # the first example: line < 80


def test_the_package_is_citable_from_the_readme_and_citation_cff():
    """CITATION.cff has a release date; the README carries a BibTeX entry for the package too (cffconvert
    2.0 drops preferred-citation, so the paper's entry alone would not say which software was used)."""
    cff = (ROOT / "CITATION.cff").read_text()
    assert re.search(r"^date-released: \d{4}-\d{2}-\d{2}$", cff, flags=re.M)
    version = re.search(r"^version: (\S+)$", cff, flags=re.M)
    title = re.search(r'^title: "(.+)"$', cff, flags=re.M)
    assert version and title
    entry = README[README.index("@software{") :]
    entry = entry[: entry.index("\n}")]
    assert f"version = {{{version.group(1)}}}" in entry and f"title = {{{title.group(1)}}}" in entry
