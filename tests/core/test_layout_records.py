"""Each record's field set is declared once: the kernel's records take their leading fields from
the dataclass the Python side reports them with (core/layout.py)."""

from __future__ import annotations

import ast
import dataclasses
import inspect
import os

import numpy as np
import pytest

from mas_rukf_env.core import layout as L
from mas_rukf_env.core import sim
from mas_rukf_env.results import SimResult

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PAIRS = [
    (L.PeriodStats, L.PeriodBuffers, sim.PeriodOutput, ("rec_x", "rec_xh", "rec_u")),
    (L.PeriodSeries, L.EpisodeResults, SimResult, ("steps", "rec_x", "rec_xh", "rec_u", "model_prob")),
]


@pytest.mark.parametrize(
    ("head", "kernel", "python", "tail"), PAIRS, ids=lambda v: getattr(v, "__name__", "")
)
def test_kernel_record_and_python_record_share_one_declaration(head, kernel, python, tail):
    names = tuple(f.name for f in dataclasses.fields(head))
    assert kernel._fields == names + tail
    assert issubclass(python, head)
    assert tuple(f.name for f in dataclasses.fields(python))[: len(names)] == names
    # the Python record adds fields, it does not declare the shared ones again
    assert not set(inspect.get_annotations(python)) & set(names)
    # numba takes it as a record: a plain namedtuple of the module
    assert kernel.__module__ == "mas_rukf_env.core.layout"
    rec = kernel(*(np.zeros(1) for _ in kernel._fields))
    assert rec._asdict().keys() == set(names + tail)


def _class_annotations(path: str) -> dict[str, list[str]]:
    """Field name -> the classes of ``path`` whose bodies annotate it."""
    with open(os.path.join(ROOT, path)) as f:
        tree = ast.parse(f.read())
    out: dict[str, list[str]] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ClassDef):
            for st in node.body:
                if isinstance(st, ast.AnnAssign) and isinstance(st.target, ast.Name):
                    out.setdefault(st.target.id, []).append(node.name)
    return out


def test_each_shared_field_is_annotated_in_one_class_only():
    files = ("mas_rukf_env/core/layout.py", "mas_rukf_env/core/sim.py", "mas_rukf_env/results.py")
    where: dict[str, list[str]] = {}
    for path in files:
        for name, classes in _class_annotations(path).items():
            where.setdefault(name, []).extend(f"{path}:{c}" for c in classes)
    for head, kernel, python, _ in PAIRS:
        users = (kernel.__name__, python.__name__)
        for f in dataclasses.fields(head):
            assert where[f.name].count(f"mas_rukf_env/core/layout.py:{head.__name__}") == 1
            again = [w for w in where[f.name] if w.endswith(users)]
            assert again == [], (f.name, again)
