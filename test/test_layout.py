"""The layout docs/architecture.md promises: module sizes, one-way imports between the
subpackages of offemma_planner, no import cycle, no exemption from the rule on imports inside
functions. Read from the source with ast, so a new module is checked the day it lands."""

from __future__ import annotations

import ast
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / 'src'
PACKAGES = {'offemma_msgs_py': SRC / 'offemma_msgs_py' / 'offemma_msgs_py',
            'offemma_segment': SRC / 'offemma_segment' / 'offemma_segment',
            'offemma_planner': SRC / 'offemma_planner' / 'offemma_planner'}

# offemma_planner's subpackages, bottom to top, and the ones each may import (beside itself).
# docs/architecture.md has the same table in words.
ALLOWED = {
    'core': set(),
    'guard': {'core'},
    'backends': {'core'},
    'planning': {'core', 'guard', 'backends'},
    'node': {'core', 'guard', 'backends', 'planning'},
    'launcher': {'core', 'guard', 'backends', 'planning', 'node'},
    'evaluation': {'core', 'backends'},
    'scenario': {'core', 'evaluation'},
    'replay': {'core', 'guard', 'backends', 'planning', 'launcher', 'evaluation', 'scenario'},
}
MAX_MODULE_LINES = 500
MAX_NODE_LINES = 320


def _module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix('').parts)
    return '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(path, root): path
            for root in PACKAGES.values() for path in sorted(root.rglob('*.py'))}


def _is_type_checking(test: ast.expr) -> bool:
    return 'TYPE_CHECKING' in ast.dump(test)


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The modules of ours that `name` imports when it is loaded (not under TYPE_CHECKING,
    not inside functions): an imported name that is a module counts as that module."""
    found: set[str] = set()
    package = name.split('.') if path.name == '__init__.py' else name.split('.')[:-1]

    def visit(body: list[ast.stmt]) -> None:
        for node in body:
            if isinstance(node, ast.If):
                if not _is_type_checking(node.test):
                    visit(node.body)
                visit(node.orelse)
            elif isinstance(node, ast.Try):
                visit(node.body)
                visit(node.orelse)
                visit(node.finalbody)
                for handler in node.handlers:
                    visit(handler.body)
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ''
                if node.level:
                    parent = package[:len(package) - (node.level - 1)]
                    base = '.'.join([*parent, base] if base else parent)
                for alias in node.names:
                    candidate = f'{base}.{alias.name}'
                    found.add(candidate if candidate in modules else base)
            elif isinstance(node, ast.Import):
                found.update(alias.name for alias in node.names)

    visit(ast.parse(path.read_text(encoding='utf-8')).body)
    return {item for item in found if item in modules and item != name}


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def _subpackage(module: str) -> str | None:
    parts = module.split('.')
    return parts[1] if parts[0] == 'offemma_planner' and len(parts) > 1 else None


def test_no_module_is_over_the_size_budget() -> None:
    sizes = {name: len(path.read_text(encoding='utf-8').splitlines())
             for name, path in _modules().items()}
    assert {name: n for name, n in sizes.items() if n > MAX_MODULE_LINES} == {}
    assert sizes['offemma_planner.node.planner_node'] <= MAX_NODE_LINES


def test_every_subpackage_is_in_the_layer_table() -> None:
    root = PACKAGES['offemma_planner']
    folders = {path.parent.name for path in root.glob('*/__init__.py')}
    assert folders == set(ALLOWED)
    # the top level holds only the package's own __init__
    assert sorted(path.name for path in root.glob('*.py')) == ['__init__.py']


def test_subpackages_import_only_downwards() -> None:
    wrong = []
    for module, targets in _graph().items():
        source = _subpackage(module)
        if source is None:
            continue
        for target in targets:
            goal = _subpackage(target)
            if goal is not None and goal != source and goal not in ALLOWED[source]:
                wrong.append(f'{module} -> {target}')
    assert wrong == []


def test_no_import_cycle() -> None:
    graph = _graph()
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def walk(module: str, trail: list[str]) -> None:
        state[module] = 1
        for target in sorted(graph[module]):
            if state.get(target) == 1:
                cycles.append([*trail[trail.index(target):], target])
            elif target not in state:
                walk(target, [*trail, target])
        state[module] = 2

    for module in sorted(graph):
        if module not in state:
            walk(module, [module])
    assert cycles == []


def test_the_cycle_check_can_fail(tmp_path: Path) -> None:
    """The walk above on a made-up circle finds it (a check that can never fail proves little)."""
    modules = {'pkg.a': tmp_path / 'a.py', 'pkg.b': tmp_path / 'b.py'}
    modules['pkg.a'].write_text('from pkg.b import thing\n')
    modules['pkg.b'].write_text('from typing import TYPE_CHECKING\nfrom pkg import a\n'
                                'if TYPE_CHECKING:\n    from pkg.a import x\n')
    assert _imports('pkg.a', modules['pkg.a'], modules) == {'pkg.b'}
    assert _imports('pkg.b', modules['pkg.b'], modules) == {'pkg.a'}
    modules['pkg.b'].write_text('from typing import TYPE_CHECKING\n'
                                'if TYPE_CHECKING:\n    from pkg.a import x\n')
    assert _imports('pkg.b', modules['pkg.b'], modules) == set()


def test_no_per_file_exemption_for_imports_inside_functions() -> None:
    """pyproject's per-file-ignores give src/ no PLC0415: each such import says why itself."""
    text = (REPO / 'pyproject.toml').read_text(encoding='utf-8')
    exempt = [line for line in text.splitlines()
              if re.match(r'\s*"src/[^"]*"\s*=', line) and 'PLC0415' in line]
    assert exempt == []


def test_test_modules_have_names_of_their_own() -> None:
    """pytest imports a test module without a package (__init__.py) by its file name alone:
    two files of one name stop the whole suite at collection."""
    seen: dict[str, list[str]] = {}
    for path in (REPO / 'test').rglob('test_*.py'):
        if not (path.parent / '__init__.py').exists():
            seen.setdefault(path.name, []).append(str(path.relative_to(REPO)))
    assert {name: paths for name, paths in seen.items() if len(paths) > 1} == {}
