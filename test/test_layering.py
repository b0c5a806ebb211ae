"""The packages' floors and the module graph, read from the source (every import, also those inside
functions): hail_msgs_py at the bottom, hail_sim and hail_hw_bridge beside each other on it (the
bench emulator alone may use hail_sim's battery model), hail_supervisor on top; no import circle
between modules."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / 'src'
PACKAGES = ('hail_msgs_py', 'hail_sim', 'hail_hw_bridge', 'hail_supervisor')
MAY_IMPORT = {
    'hail_msgs_py': set(),
    'hail_sim': {'hail_msgs_py'},
    'hail_hw_bridge': {'hail_msgs_py'},
    'hail_supervisor': {'hail_msgs_py', 'hail_sim', 'hail_hw_bridge'},
}
# the emulator simulates the test pack with the sim's battery model
EXCEPTIONS = {('hail_hw_bridge.emulator', 'hail_sim.battery')}


def modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        root = SRC / pkg
        for path in (root / pkg).rglob('*.py'):
            rel = path.relative_to(root).with_suffix('')
            parts = rel.parts[:-1] if rel.name == '__init__' else rel.parts
            out['.'.join(parts)] = path
    return out


def imports_of(name: str, path: Path) -> set[str]:
    """Every hail module ``name`` imports (absolute and relative, at any depth of the code)."""
    is_pkg = path.name == '__init__.py'
    base = name.split('.') if is_pkg else name.split('.')[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                stem = '.'.join(base[:len(base) - node.level + 1] + ([node.module] if node.module else []))
            else:
                stem = node.module or ''
            found.add(stem)
            found |= {f'{stem}.{a.name}' for a in node.names}
    return {m for m in found if m.split('.')[0] in PACKAGES}


def graph() -> dict[str, set[str]]:
    mods = modules()
    g = {}
    for name, path in mods.items():
        # an import of a module's attribute names that module; of a package, its __init__
        deps = set()
        for m in imports_of(name, path):
            while m and m not in mods:
                m = m.rpartition('.')[0]
            if m and m != name:
                deps.add(m)
        g[name] = deps
    return g


def test_each_package_imports_only_the_floors_below_it():
    bad = []
    for mod, deps in graph().items():
        pkg = mod.split('.')[0]
        for d in deps:
            dpkg = d.split('.')[0]
            if dpkg == pkg or dpkg in MAY_IMPORT[pkg]:
                continue
            if any(mod.startswith(a) and d.startswith(b) for a, b in EXCEPTIONS):
                continue
            bad.append(f'{mod} -> {d}')
    assert not bad, 'imports across the floors:\n' + '\n'.join(sorted(bad))


def test_no_import_circles():
    g = graph()
    cycles = []
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for d in sorted(g.get(m, ())):
            if d.rpartition('.')[0] == m or m.rpartition('.')[0] == d:
                continue  # a package and its own modules (__init__ re-exports) are one unit
            if state.get(d) == 1:
                cycles.append(' -> '.join(stack[stack.index(d):] + [d]))
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(g):
        if m not in state:
            visit(m)
    assert not cycles, 'import circles:\n' + '\n'.join(cycles)


def test_the_checks_see_a_violation(tmp_path):
    """The reader finds imports inside functions and relative ones (what the checks rely on)."""
    p = tmp_path / 'm.py'
    p.write_text('def f():\n    from hail_sim.config import load_trial\n    from .core import x\n')
    found = imports_of('hail_hw_bridge.bridge_node', p)
    assert {'hail_sim.config', 'hail_hw_bridge.core', 'hail_hw_bridge.core.x'} <= found
