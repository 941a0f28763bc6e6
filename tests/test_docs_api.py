"""docs/build_api.py: the reST forms pdoc leaves alone, and the top page's module list."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def build_api():
    spec = importlib.util.spec_from_file_location("build_api", ROOT / "docs" / "build_api.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_literal_block_becomes_a_fenced_block(build_api):
    doc = "Public API::\n\n    import os\n    os.getcwd()\n\nAfter it."
    assert build_api.rst_literals(doc) == (
        "Public API:\n\n```python\nimport os\nos.getcwd()\n```\n\nAfter it."
    )


def test_literal_block_forms(build_api):
    # " ::" drops the marker; a lone "::" line goes; a block that is not Python gets no language
    assert build_api.rst_literals("Tree ::\n\n    a/\n      b\n") == "Tree\n\n```\na/\n  b\n```\n"
    assert build_api.rst_literals("Text.\n\n::\n\n    x = 1\n") == "Text.\n\n```python\nx = 1\n```\n"
    # no blank line before the indented text: a definition list, not a literal block
    assert build_api.rst_literals("Keys::\n    a\n") == "Keys::\n    a\n"
    # inside an existing fence nothing changes
    fenced = "```\nx::\n\n    y\n```"
    assert build_api.rst_literals(fenced) == fenced


def test_wrapped_double_backticks_are_joined(build_api):
    doc = "call ``f(a,\n    b)`` and ``g``.\n\n``not\n\nacross paragraphs``"
    assert build_api.rst_literals(doc) == "call ``f(a, b)`` and ``g``.\n\n``not\n\nacross paragraphs``"


def test_top_page_lists_modules_and_renders_rest(build_api):
    pdoc_doc = pytest.importorskip("pdoc.doc")
    import pdoc.render

    build_api.configure()
    names = ["mas_rukf_env", "mas_rukf_env.simulate", "mas_rukf_env.config", "mas_rukf_env.envs"]
    names += ["mas_rukf_env.core._jit"]
    all_modules = {n: pdoc_doc.Module.from_name(n) for n in names}
    html = pdoc.render.html_module(all_modules["mas_rukf_env"], all_modules)
    nav = html[html.index("<nav") : html.index("</nav>")]
    sidebar = re.findall(r'<li><a href="mas_rukf_env/([\w/]+)\.html">(\w+)</a></li>', nav)
    # subpackages first, then modules; private ones left out; not only `simulate`
    assert sidebar == [("envs", "envs"), ("config", "config"), ("simulate", "simulate")]
    index = html[html.index('id="modules"') :]
    assert '<dt><a href="mas_rukf_env/config.html">mas_rukf_env.config</a></dt>' in index
    body = re.sub(r"<pre>.*?</pre>", "", html, flags=re.DOTALL)  # the sources keep their reST
    assert "::</p>" not in body and "``" not in body and ":mod:`" not in body
    assert "<p>Public API:</p>" in html
    assert '<code><span class="kn">import</span>' in html  # the literal block, highlighted
    assert '<code><a href="mas_rukf_env/envs.html">mas_rukf_env.envs</a></code>' in html  # :mod:
