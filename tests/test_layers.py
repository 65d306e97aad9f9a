"""The package's layers: no import from a lower layer to a higher one, no import cycle.

Reads every module's imports with ``ast`` (those inside functions and under
``TYPE_CHECKING`` too: a lazy import is still a dependency) and checks them against the
layers each subpackage's docstring names under "May import:".
"""

import ast
import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "sewb_drake"
LAYERS = ("scene", "model", "control", "baselines", "diagram", "drivers", "sim", "app")
# what each layer may import besides itself (sewb_drake/__init__.py's table)
ALLOWED = {
    "errors": set(),
    "scene": {"errors"},
    "model": {"scene", "errors"},
    "control": {"model", "scene", "errors"},
    "baselines": {"control", "model", "scene", "errors"},
    "diagram": {"baselines", "control", "model", "scene", "errors"},
    "drivers": {"model", "scene", "errors"},
    "sim": {"drivers", "diagram", "baselines", "control", "model", "scene", "errors"},
    "app": set(LAYERS) | {"errors"},
}


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def imports_of(path: Path, known: dict[str, Path]) -> set[str]:
    """The package's modules that ``path`` imports (a module, or a package's __init__)."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base
                       for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in known:  # sewb_drake.x.y.attr -> the module that holds it
                t = t.rpartition(".")[0]
            if t.startswith("sewb_drake") and t != name:
                found.add(t)
    return found


def layer_of(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "root"


def graph() -> dict[str, set[str]]:
    known = modules()
    return {m: imports_of(p, known) for m, p in known.items()}


def upward_imports(edges: dict[str, set[str]]) -> list[str]:
    bad = []
    for source, targets in sorted(edges.items()):
        layer = layer_of(source)
        if layer == "root":
            allowed = set()
        else:
            allowed = ALLOWED[layer] | {layer}
        for target in sorted(targets):
            if layer_of(target) not in allowed:
                bad.append(f"{source} ({layer}) imports {target} ({layer_of(target)})")
    return bad


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return found


def test_every_layer_is_a_folder_with_its_rule_in_its_docstring():
    for layer in LAYERS:
        init = PACKAGE / layer / "__init__.py"
        assert init.exists(), f"{init} missing"
        doc = ast.get_docstring(ast.parse(init.read_text())) or ""
        match = re.search(r"May import:(.*?)(?:[.;]\s|\.$)", doc, re.S)
        assert match, f"{init}: its docstring has no 'May import:' line"
        text = match.group(1)
        named = set(re.findall(r"``(?:sewb_drake\.)?(\w+)``", text))
        if "every layer" in text:
            named = set(LAYERS) | {"errors"}
        assert named == ALLOWED[layer], (f"{init}: its docstring allows {sorted(named)}, "
                                         f"the rule {sorted(ALLOWED[layer])}")
    top = {p.stem for p in PACKAGE.glob("*.py")} - {"__init__"}
    assert top == {"errors"}, f"modules outside the layers' folders: {sorted(top - {'errors'})}"


def test_no_import_goes_up_a_layer():
    bad = upward_imports(graph())
    assert not bad, "imports against the layers:\n" + "\n".join(bad)


def test_no_import_cycle():
    found = cycles(graph())
    assert not found, "import cycles: " + "; ".join(" <-> ".join(c) for c in found)


def test_the_checks_catch_an_upward_import_and_a_cycle():
    edges = {"sewb_drake.control.sewb": {"sewb_drake.baselines.double_cbf"},
             "sewb_drake.baselines.double_cbf": {"sewb_drake.control.sewb"}}
    assert upward_imports(edges) == [
        "sewb_drake.control.sewb (control) imports sewb_drake.baselines.double_cbf "
        "(baselines)"]
    assert cycles(edges) == [["sewb_drake.baselines.double_cbf", "sewb_drake.control.sewb"]]


@pytest.mark.parametrize("source, expected", [
    ("from sewb_drake.control import aci\n", {"sewb_drake.control.aci"}),
    ("def f():\n    from sewb_drake.app.bench import bench\n", {"sewb_drake.app.bench"}),
    ("import sewb_drake.baselines\n", {"sewb_drake.baselines"}),
    ("from . import qp\n", {"sewb_drake.control.qp"}),
])
def test_imports_are_read_where_they_hide(tmp_path, source, expected):
    path = PACKAGE / "control" / "_probe_of_test_layers.py"
    path.write_text(source)
    try:
        assert imports_of(path, modules()) == expected
    finally:
        path.unlink()
