"""The package's layout: every import of hslam's (module-level or inside a function)
points down the layer order or within its layer, the modules import each other in no
cycle, and nothing in ``tools/`` is imported by a test or another tool."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "hslam"

# Lowest first. A module may import its own layer and the layers below it.
LAYERS = [
    ("base", ["hslam", "hslam.types", "hslam.se2", "hslam.errors", "hslam.options"]),
    ("io, preprocess", ["hslam.io", "hslam.preprocess"]),
    ("matching", ["hslam.matching"]),
    ("mapping", ["hslam.mapping"]),
    ("odometry, local SLAM, estimation", ["hslam.odometry", "hslam.local_slam", "hslam.estimation"]),
    ("config", ["hslam.config"]),
    ("pipeline", ["hslam.pipeline"]),
    ("eval, plotting, sim (never runner or cli)", ["hslam.eval", "hslam.plotting", "hslam.sim"]),
    ("runner", ["hslam.runner"]),
    ("cli", ["hslam.cli", "hslam.__main__"]),
]


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _layer(module: str) -> int:
    """The layer of ``module``: the longest listed prefix wins (``hslam`` itself is the package face)."""
    best, depth = None, -1
    for k, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and p.count(".") > depth:
                best, depth = k, p.count(".")
    assert best is not None, f"{module} is in no layer of tests/test_layers.py: place it"
    return best


def _imports(path: Path) -> set[str]:
    """Every hslam module ``path`` imports, resolved to the deepest module that exists."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(base)
                stem = f"{base}.{node.module}" if node.module else base
            else:
                stem = node.module or ""
            targets = [f"{stem}.{a.name}" for a in node.names]  # a module, or a name of ``stem``
        else:
            continue
        for t in targets:
            if t == "hslam" or t.startswith("hslam."):
                found.add(_existing(t))
    # a module's own packages run before it whatever it imports: not an edge
    return {m for m in found if m != name and not name.startswith(m + ".")}


def _existing(module: str) -> str:
    """``module`` cut back to a module file or package that exists (``from x import name``)."""
    parts = module.split(".")
    while parts:
        p = ROOT.joinpath(*parts)
        if p.with_suffix(".py").is_file() or (p / "__init__.py").is_file():
            return ".".join(parts)
        parts.pop()
    raise AssertionError(f"import of {module}: no such module")


def _graph() -> dict[str, set[str]]:
    return {_module_name(p): _imports(p) for p in sorted(PACKAGE.rglob("*.py"))}


def test_every_import_points_down_the_layers():
    wrong = []
    for module, deps in _graph().items():
        for dep in sorted(deps):
            if dep == "hslam":
                continue  # the package face (its __version__): below everything
            if _layer(dep) > _layer(module):
                wrong.append(f"{module} ({LAYERS[_layer(module)][0]}) imports {dep} ({LAYERS[_layer(dep)][0]})")
    assert not wrong, "imports up the layer order:\n" + "\n".join(wrong)


def test_no_import_cycles():
    graph = _graph()
    cycles, state = [], {}

    def visit(m, stack):
        state[m] = "open"
        stack.append(m)
        for d in sorted(graph.get(m, ())):
            if d == "hslam" or d not in graph:
                continue
            if state.get(d) == "open":
                cycles.append(" -> ".join(stack[stack.index(d):] + [d]))
            elif d not in state:
                visit(d, stack)
        stack.pop()
        state[m] = "done"

    for m in graph:
        if m not in state:
            visit(m, [])
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


def test_the_layer_check_can_fail(tmp_path, monkeypatch):
    """The walker sees a function-local relative import up the order (what a cycle hides in)."""
    fake = tmp_path / "hslam" / "io"
    fake.mkdir(parents=True)
    (tmp_path / "hslam" / "__init__.py").write_text("")
    (tmp_path / "hslam" / "pipeline.py").write_text("")
    (fake / "__init__.py").write_text("")
    (fake / "bad.py").write_text("def f():\n    from ..pipeline import Pipeline\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    assert _imports(fake / "bad.py") == {"hslam.pipeline"}
    assert _layer("hslam.pipeline") > _layer("hslam.io.bad")


def test_matplotlib_only_in_plotting():
    users = [str(p.relative_to(ROOT)) for p in PACKAGE.rglob("*.py")
             if any(isinstance(n, (ast.Import, ast.ImportFrom)) and
                    any((a.name if isinstance(n, ast.Import) else (n.module or "")).startswith("matplotlib")
                        for a in (n.names if isinstance(n, ast.Import) else [n]))
                    for n in ast.walk(ast.parse(p.read_text(encoding="utf-8"))))]
    assert users == ["hslam/plotting.py"]


@pytest.mark.parametrize("where", ["tests", "tools"])
def test_no_tool_is_imported(where):
    """Tools are thin command lines over hslam: no test and no other tool imports one."""
    tools = {p.stem for p in (ROOT / "tools").glob("*.py")}
    offenders = []
    for p in sorted((ROOT / where).glob("*.py")):
        if p.resolve() == Path(__file__).resolve():
            continue
        text = p.read_text(encoding="utf-8")
        for n in ast.walk(ast.parse(text)):
            names = [a.name for a in n.names] if isinstance(n, ast.Import) else \
                [n.module or ""] if isinstance(n, ast.ImportFrom) and not n.level else []
            offenders += [f"{p.name} imports {m}" for m in names if m.split(".")[0] in tools | {"tools"}]
        if "spec_from_file_location" in text and '"tools"' in text:
            offenders.append(f"{p.name} loads a file of tools/ by path")
    assert not offenders, offenders


def _readme_tree() -> list[tuple[int, list[str]]]:
    """The README's Layout tree: ``(indent, [hslam/... paths])`` per line. A line lists paths in its
    first column (up to two spaces); an indented line's later names sit in its first name's folder."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    block = text.split("## Layout", 1)[1].split("```text", 1)[1].split("```", 1)[0]
    lines = []
    for raw in block.splitlines():
        if not raw.strip() or not raw.startswith(" "):  # hslam/ itself
            continue
        indent = len(raw) - len(raw.lstrip())
        names = raw.strip().split("  ", 1)[0].split()
        folder = names[0].rpartition("/")[0] + "/" if indent > 2 else ""
        lines.append((indent, [f"hslam/{names[0]}"] + [f"hslam/{folder}{n}" for n in names[1:]]))
    return lines


def test_readme_layout_matches_the_tree():
    tree = _readme_tree()
    listed = {p for _, paths in tree for p in paths}
    missing = [p for p in sorted(listed) if not (ROOT / p).exists()]
    assert not missing, f"README's Layout names what is not in the tree: {missing}"
    # a module is shown by name, or by its folder when no file of that folder is named
    named_dirs = {p.rpartition("/")[0] + "/" for p in listed if not p.endswith("/")}
    shown = lambda m: m in listed or (m.rpartition("/")[0] + "/" in listed  # noqa: E731
                                      and m.rpartition("/")[0] + "/" not in named_dirs)
    modules = sorted(str(p.relative_to(ROOT)) for p in PACKAGE.rglob("*.py")
                     if p.name not in ("__init__.py", "__main__.py"))
    unlisted = [m for m in modules if not shown(m)]
    assert not unlisted, f"modules the README's Layout does not show: {unlisted}"
    # the unindented lines are the layers, lowest first
    order = [_layer(_module_name(ROOT / (p + "__init__.py" if p.endswith("/") else p)))
             for indent, paths in tree if indent == 2 for p in paths]
    assert order == sorted(order), f"README's Layout lines are not in layer order: {order}"
