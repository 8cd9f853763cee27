"""The package's layout by layer, read from the source with ``ast``:

- the model imports nothing of the engine but its leaf of kernels (``engine.fastmath``), and
  neither the model nor the engine imports the experiments, the paper's figures and claims or
  the command line;
- no module imports another module's private (``_``-prefixed) name;
- the imports a module makes when it is loaded form no cycle;
- the package puts no import hook on ``sys.meta_path``: a module's name before the layout is
  not found, and a config that names a component by one gets the new name in its error.
"""

import ast
import importlib
import sys
from pathlib import Path

import pytest

import fmomr_jax
from fmomr_jax.registry import BEFORE_THE_LAYOUT

PACKAGE = Path(fmomr_jax.__file__).resolve().parent


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(["fmomr_jax", *parts])] = path
    return out


MODULES = _modules()


def _imports(name: str, path: Path, *, module_level_only: bool):
    """(imported module, names) of each ``from ... import`` and ``import`` of the package."""
    tree = ast.parse(path.read_text())
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    nodes = tree.body if module_level_only else list(ast.walk(tree))
    for node in nodes:
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.startswith("fmomr_jax"):
                yield target, [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("fmomr_jax"):
                    yield a.name, []


def _layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 2 or (len(parts) == 2 and parts[1] in ("model", "engine")) else "top"


def test_the_model_and_the_engine_import_nothing_above_them():
    above = ("fmomr_jax.experiments", "fmomr_jax.paper.figures", "fmomr_jax.paper.claims", "fmomr_jax.cli")
    bad = []
    for name, path in MODULES.items():
        layer = _layer(name)
        if layer not in ("model", "engine"):
            continue
        for target, _ in _imports(name, path, module_level_only=False):
            if target.startswith(above):
                bad.append(f"{name} imports {target}")
            if layer == "model" and target.startswith("fmomr_jax.engine") and target != "fmomr_jax.engine.fastmath":
                bad.append(f"{name} imports {target}")
    assert not bad, bad


def test_no_module_imports_another_modules_private_names():
    bad = []
    for name, path in MODULES.items():
        for target, names in _imports(name, path, module_level_only=False):
            for imported in names:
                if imported.startswith("_") and not imported.startswith("__") and target != name:
                    bad.append(f"{name}: from {target} import {imported}")
    assert not bad, bad


def _graph(*, module_level_only: bool) -> dict[str, set]:
    graph = {}
    for name, path in MODULES.items():
        targets = set()
        for target, names in _imports(name, path, module_level_only=module_level_only):
            # "from pkg import module" imports that module; "from module import name" the module.
            for imported in names:
                if f"{target}.{imported}" in MODULES:
                    targets.add(f"{target}.{imported}")
            if target in MODULES:
                targets.add(target)
        graph[name] = targets - {name}
    # Loading a module loads its packages' __init__ first; those are light here except the top
    # one, which re-exports the public names (and which the CLI imports for __version__).
    graph["fmomr_jax"] = set()
    for targets in graph.values():
        targets.discard("fmomr_jax")
    return graph


def _assert_no_cycle(graph):
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(nxt):] + [nxt]))
            if nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)


def test_the_module_level_imports_form_no_cycle():
    _assert_no_cycle(_graph(module_level_only=True))


def test_the_imports_inside_functions_form_no_cycle_either():
    """An import inside a function still ties the two modules: no cycle through those either
    (the search and its report share their records' module; the registry checks a component's
    kind without importing the model; the results' tables import the engine's leaves only)."""
    _assert_no_cycle(_graph(module_level_only=False))


def test_the_cycle_check_finds_a_cycle():
    with pytest.raises(AssertionError, match="import cycle: a -> b -> a"):
        _assert_no_cycle({"a": {"b"}, "b": {"a"}})


def test_the_package_puts_no_import_hook_on_the_path():
    assert not [f for f in sys.meta_path if type(f).__module__.startswith("fmomr_jax")]
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("fmomr_jax.closed_loop")


@pytest.mark.parametrize("old", sorted(BEFORE_THE_LAYOUT))
def test_a_module_name_before_the_layout_is_gone_and_its_new_name_is_listed(old):
    assert importlib.import_module(BEFORE_THE_LAYOUT[old]).__name__ == BEFORE_THE_LAYOUT[old]
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module(old)


def test_a_component_named_by_a_module_name_before_the_layout_gets_the_new_name():
    with pytest.raises(fmomr_jax.ConfigError) as err:
        fmomr_jax.load_config("nominal", {"components": {"outer": "fmomr_jax.controllers:PaperOuter"}})
    assert len(str(err.value).splitlines()) == 1
    assert "it is 'fmomr_jax.model.controllers' now: write \"fmomr_jax.model.controllers:PaperOuter\"" in str(err.value)
    cfg = fmomr_jax.load_config("nominal", {"components": {"outer": "fmomr_jax.model.controllers:PaperOuter"}},
                                sets=["outer.T_x=1", "outer.T_y=0.5", "outer.T_theta=1"])
    assert type(cfg.params.outer) is fmomr_jax.PaperOuter
    assert fmomr_jax.paper.scenario is importlib.import_module("fmomr_jax.paper.claims").scenario


def test_the_registry_names_each_kinds_base_class_and_checks_the_kind():
    from fmomr_jax.registry import BASES, KINDS, is_component_of

    assert set(BASES) == set(KINDS)
    for kind, name in BASES.items():
        base = getattr(fmomr_jax, name)
        assert base.kind == kind and is_component_of(kind, base)
        assert not is_component_of("outer" if kind != "outer" else "inner", base)
    with pytest.raises(TypeError, match=r"allowed a subclass of OuterLaw"):
        fmomr_jax.register("outer", "not_a_law", fmomr_jax.PaperInner)
