"""The package's layers: every import of a module under python/d4rt (lazy imports inside
functions included) goes to its own group or down to a lower layer, and no two groups
import each other, directly or through others. A group is a top-level module or package
of d4rt (``d4rt.io``, ``d4rt.types``); ``d4rt`` itself is the public API on top."""

from __future__ import annotations

import ast
import functools
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "python" / "d4rt"

#: bottom to top; a group imports only its own modules and groups of lower layers, never a
#: group of its own layer (so the groups of a layer are independent of each other)
LAYERS = (
    # foundations: numpy-level helpers, records, the Rust core
    ("d4rt._core", "d4rt.atomic", "d4rt.confidence", "d4rt.device", "d4rt.extras", "d4rt.pixels", "d4rt.transforms",
     "d4rt.weights"),
    ("d4rt.geometry",),
    ("d4rt.threads", "d4rt.types"),
    ("d4rt.queries",),
    # files and pictures: reading/writing videos, frames, formats, exports | drawing
    ("d4rt.io", "d4rt.viz"),
    ("d4rt.model",),
    # inference (never reads training data) | training data: clips, synthetic scenes, dataset
    # parsers | the oracle test double of the model
    ("d4rt.pipeline", "d4rt.data", "d4rt.testing"),
    # training | evaluation (benchmark readers, metrics, runs through the pipeline)
    ("d4rt.train", "d4rt.eval"),
    # a reconstruction's output folder (files + pictures + aligned trajectory) | a stream's | many videos
    ("d4rt.outputs", "d4rt.stream_outputs", "d4rt.batch"),
    ("d4rt.viewer", "d4rt.demo"),
    ("d4rt.cli",),
    ("d4rt", "d4rt.__main__"),
)


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@functools.cache
def modules() -> dict[str, Path]:
    """Every module of the package by dotted name (the Rust extension as ``d4rt._core``)."""
    found = {module_name(p): p for p in PACKAGE.rglob("*.py")}
    found["d4rt._core"] = PACKAGE / "_core"
    return found


def imported(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    """The d4rt modules ``name`` imports anywhere in its source (``from a import b`` counts
    ``a.b`` when that is a module, else ``a``); a ValueError names an import of a module
    that does not exist."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    targets = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf8"))):
        if isinstance(node, ast.Import):
            targets |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parent + ([base] if base else []))
            targets |= {f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names}
    ours = {t for t in targets if t == "d4rt" or t.startswith("d4rt.")}
    missing = sorted(ours - set(known))
    if missing:
        raise ValueError(f"{name} imports modules that do not exist: {missing}")
    return ours - {name}


def group(name: str) -> str:
    return ".".join(name.split(".")[:2])


def import_graph() -> dict[str, set[str]]:
    """module -> the d4rt modules it imports."""
    known = modules()
    return {name: imported(name, path, known) for name, path in known.items() if path.suffix == ".py"}


def package(name: str) -> str:
    """The innermost package holding module ``name`` (a top-level module is its own)."""
    return name if modules()[name].name == "__init__.py" or name.count(".") < 2 else name.rpartition(".")[0]


def group_graph(graph: dict[str, set[str]], key=group) -> dict[str, set[str]]:
    """The graph between the ``key`` of its modules (groups, or packages)."""
    edges: dict[str, set[str]] = {}
    for name, targets in graph.items():
        edges.setdefault(key(name), set()).update(key(t) for t in targets if key(t) != key(name))
    return edges


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one node (Tarjan)."""
    index, low, stack, on, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while not component or component[-1] != v:
                component.append(stack.pop())
                on.discard(component[-1])
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return found


def test_every_group_has_a_layer():
    layer_of = {g for layer in LAYERS for g in layer}
    assert {group(m) for m in modules()} - layer_of == set()


def test_imports_go_down_the_layers():
    layer_of = {g: i for i, layer in enumerate(LAYERS) for g in layer}
    upward = sorted(f"{name} -> {target}" for name, targets in import_graph().items() for target in targets
                    if group(target) != group(name) and layer_of[group(target)] >= layer_of[group(name)])
    assert upward == []


def test_no_import_cycles():
    graph = import_graph()
    assert cycles(graph) == []
    assert cycles(group_graph(graph)) == []
    assert cycles(group_graph(graph, package)) == []  # nested packages too (d4rt.eval.datasets)


def test_the_checks_see_upward_and_lazy_imports(tmp_path):
    """A lazy upward import and a cycle are found (the checks above can fail)."""
    module = tmp_path / "d4rt" / "io" / "late.py"
    module.parent.mkdir(parents=True)
    module.write_text("def f():\n    from d4rt.viz.images import colorize\n    from ..data import clip\n")
    known = {"d4rt.io.late": module, "d4rt.viz.images": module, "d4rt.data.clip": module, "d4rt.data": module}
    assert imported("d4rt.io.late", module, known) == {"d4rt.viz.images", "d4rt.data.clip"}
    module.write_text("def f():\n    from d4rt.data.readers import read_video\n")
    with pytest.raises(ValueError, match=r"d4rt.io.late imports modules that do not exist: \['d4rt.data.readers'\]"):
        imported("d4rt.io.late", module, known)
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
