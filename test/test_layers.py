"""Layers point one way: no import circle, config imports nothing, a config loads no kernel."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ('water_tank_sim', 'msg_adapters')


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob('*.py')):
            parts = list(path.relative_to(ROOT).with_suffix('').parts)
            if parts[-1] == '__init__':
                parts.pop()
            out['.'.join(parts)] = path
    return out


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == 'TYPE_CHECKING') or (
        isinstance(test, ast.Attribute) and test.attr == 'TYPE_CHECKING')


def _imports(tree: ast.Module, module: str, is_pkg: bool, mods: dict, functions: bool):
    """Modules of the project that ``module`` imports when it runs (not TYPE_CHECKING ones;
    with ``functions`` also the imports inside its functions)."""
    here = module if is_pkg else module.rpartition('.')[0]
    found: set[str] = set()

    def visit(body):
        for node in body:
            if isinstance(node, ast.If) and _is_type_checking(node):
                continue
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name in mods:
                        found.add(a.name)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = here
                    for _ in range(node.level - 1):
                        base = base.rpartition('.')[0]
                    base = f'{base}.{node.module}' if node.module else base
                else:
                    base = node.module or ''
                for a in node.names:
                    if f'{base}.{a.name}' in mods:
                        found.add(f'{base}.{a.name}')
                    elif base in mods:
                        found.add(base)
            elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                if functions:
                    visit(node.body)
            elif isinstance(node, ast.ClassDef):
                visit(node.body)
            for field in ('body', 'orelse', 'finalbody', 'handlers'):
                if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                    sub = getattr(node, field, None)
                    if isinstance(sub, list) and sub and isinstance(sub[0], ast.AST):
                        visit(sub)

    visit(tree.body)
    found.discard(module)
    return found


def _graph(functions: bool) -> dict[str, set[str]]:
    mods = _modules()
    graph = {}
    for name, path in mods.items():
        tree = ast.parse(path.read_text(), str(path))
        graph[name] = _imports(tree, name, path.name == '__init__.py', mods, functions)
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def dfs(u):
        state[u] = 1
        stack.append(u)
        for v in sorted(graph[u]):
            if state.get(v) == 1:
                return [*stack[stack.index(v):], v]
            if v not in state:
                found = dfs(v)
                if found:
                    return found
        stack.pop()
        state[u] = 2
        return None

    for u in sorted(graph):
        if u not in state:
            found = dfs(u)
            if found:
                return found
    return None


def test_runtime_import_graph_has_no_circle():
    """No module of water_tank_sim or msg_adapters imports itself back, top level or lazily."""
    graph = _graph(functions=True)
    assert len(graph) > 50
    assert 'water_tank_sim.scenes.water' in graph['water_tank_sim.scenes']
    assert _cycle(graph) is None, ' -> '.join(_cycle(graph))


def test_cycle_finder_finds_a_circle():
    """The check above can fail: the old config -> scenes -> water scenes -> ... -> config."""
    graph = _graph(functions=True)
    graph['water_tank_sim.config'].add('water_tank_sim.scenes')
    assert _cycle(graph) is not None


def test_config_imports_nothing_but_errors():
    """config is the bottom layer: the only package module it imports is errors (a leaf)."""
    graph = _graph(functions=True)
    assert graph['water_tank_sim.config'] <= {'water_tank_sim.errors'}
    assert graph['water_tank_sim.errors'] <= {'msg_adapters.errors'}
    assert graph['msg_adapters.errors'] == set()


def test_validating_a_config_loads_no_fluid_kernel():
    """make_config for every scene, in a fresh interpreter, imports neither Numba nor a model."""
    code = ('import json, sys\n'
            'from water_tank_sim.config import make_config\n'
            'from water_tank_sim.scenes import SCENES\n'
            'for s in SCENES: make_config({"scene": s})\n'
            'print(json.dumps([len(SCENES)] + sorted(m for m in sys.modules if m == "numba"'
            ' or m.startswith("water_tank_sim.fluids.") and m.rpartition(".")[2] in'
            ' ("base", "pbf", "clavet", "kernels", "models"))))\n')
    out = subprocess.run([sys.executable, '-c', code], check=True, capture_output=True,
                         text=True, cwd=ROOT, timeout=120).stdout
    count, *loaded = json.loads(out.strip().splitlines()[-1])
    assert count >= 11
    assert loaded == []


def test_one_error_family():
    """Both InputErrors are one family; every package error is a SimError."""
    import msg_adapters as ma
    from water_tank_sim.bags.errors import BagError
    from water_tank_sim.errors import ConfigError, InputError, SimError
    from water_tank_sim.render.errors import RenderError

    assert issubclass(InputError, ma.InputError)
    assert issubclass(InputError, SimError)
    for cls in (ConfigError, BagError, RenderError):
        assert issubclass(cls, SimError)


def test_benchmarks_are_not_in_the_package():
    """benchmarks/ lives beside the package (not installed); bench without it says why."""
    from water_tank_sim import cli

    assert not (ROOT / 'water_tank_sim' / 'benchmarks').exists()
    assert cli.benchmarks_dir() == ROOT
    code = ('import sys\n'
            'from water_tank_sim import cli\n'
            'cli.benchmarks_dir = lambda: None\n'
            'sys.exit(cli.main(["bench", "perf", "--quick"]))\n')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         cwd=ROOT, timeout=120)
    assert out.returncode == 2
    assert 'source checkout' in out.stderr and 'benchmarks/' in out.stderr


MAX_PARAMETERS = 10


def test_no_function_takes_more_than_ten_parameters():
    """Small interfaces: arrays that travel together go in a named tuple (self/cls not
    counted, *args and **kwargs count one each)."""
    wide = []
    for module, path in _modules().items():
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            a = node.args
            names = [x.arg for x in a.posonlyargs + a.args + a.kwonlyargs]
            count = len(names) + (a.vararg is not None) + (a.kwarg is not None)
            if names and names[0] in ('self', 'cls'):
                count -= 1
            if count > MAX_PARAMETERS:
                wide.append(f'{module}.{node.name}: {count}')
    assert not wide, wide
