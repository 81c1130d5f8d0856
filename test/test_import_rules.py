"""The package's import rules, read from the import graph of the sources (``ast``, no import).

Every ``import`` and ``from ... import`` of a module counts, wherever it stands: at the top, in
a function, under ``if TYPE_CHECKING:``; relative imports are resolved against the module's
package, and ``importlib.import_module('a.b')`` with a literal name counts too. The rules:

- ``ltmap_ros.core`` imports numpy, the standard library and ``ltmap_ros.core`` only (and the
  bare ``ltmap_ros`` for ``__version__``: importing ``ltmap_ros.core`` runs it anyway);
- ``vision``, ``bag``, ``paper``, ``synth`` (and ``sim`` while it exists) import no
  ``ltmap_ros.ros`` and no CLI module;
- ``bag`` imports no simulator (``paper``, ``synth``, ``sim``);
- ``ros`` imports no CLI module;
- nothing outside the CLI imports a CLI module.

A CLI module is ``ltmap_ros.cli`` and everything below it, and, until every subcommand has
moved into ``ltmap_ros/cli/``, any module named ``*_cli``; the rules for ``vision``, ``bag``,
the simulators and ``ros`` are about their library modules, not about a CLI module that still
stands among them. A rule about a package that does not exist has nothing to check.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path
import sys
from typing import Callable, Iterator

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = 'ltmap_ros'
SIMULATORS = ('paper', 'synth', 'sim')

#: Imports that break a rule today and that the package layout of issue 8 removes. Each entry is
#: (importing module, imported module). The list is to be empty once that layout is merged; an
#: entry whose import is gone fails :func:`test_known_violations_still_exist`, so it cannot
#: linger.
KNOWN_VIOLATIONS: frozenset[tuple[str, str]] = frozenset()


@dataclass(frozen=True)
class Import:
    """One import statement's target, where it stands.

    :param module: dotted name of the importing module.
    :param path: the importing file, relative to the checked root.
    :param line: 1-based line of the statement.
    :param target: dotted name of the imported module.
    """

    module: str
    path: str
    line: int
    target: str


@dataclass(frozen=True)
class Violation:
    """An import that breaks a rule."""

    found: Import
    rule: str

    def __str__(self) -> str:
        """Return ``path:line: module imports target (rule)``."""
        return (f'{self.found.path}:{self.found.line}: {self.found.module} imports '
                f'{self.found.target} ({self.rule})')


def module_name(root: Path, path: Path) -> str:
    """Return the dotted module name of ``path`` (a ``.py`` file below ``root``)."""
    parts = list(path.relative_to(root).with_suffix('').parts)
    if parts[-1] == '__init__':
        parts.pop()
    return '.'.join(parts)


def _is_module(root: Path, name: str) -> bool:
    base = root.joinpath(*name.split('.'))
    return base.with_suffix('.py').is_file() or (base / '__init__.py').is_file()


def imports_of(root: Path, path: Path) -> Iterator[Import]:
    """Yield every module ``path`` imports, anywhere in the file.

    :param root: the folder that holds the top-level package (module names start below it).
    :param path: a ``.py`` file below ``root``.
    """
    module = module_name(root, path)
    package = module if path.name == '__init__.py' else module.rpartition('.')[0]
    relative = path.relative_to(root).as_posix()
    tree = ast.parse(path.read_text(encoding='utf-8'), filename=str(path))
    for node in ast.walk(tree):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package.split('.')[:len(package.split('.')) - (node.level - 1)]
                base = '.'.join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ''
            targets = [base]
            # ``from package import submodule`` imports the submodule too.
            targets += [f'{base}.{alias.name}' for alias in node.names
                        if _is_module(root, f'{base}.{alias.name}')]
        elif (isinstance(node, ast.Call) and node.args
                and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)
                and ((isinstance(node.func, ast.Attribute) and node.func.attr == 'import_module')
                     or (isinstance(node.func, ast.Name)
                         and node.func.id in ('import_module', '__import__')))):
            targets = [node.args[0].value]
        for target in targets:
            if target and target != '__future__':
                yield Import(module, relative, node.lineno, target)


def import_graph(root: Path, package: str = PACKAGE) -> list[Import]:
    """Return every import of every module of ``package`` below ``root``, in file order."""
    found: list[Import] = []
    for path in sorted((root / package).rglob('*.py')):
        found.extend(imports_of(root, path))
    return found


def _within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + '.')


def is_cli(name: str, package: str = PACKAGE) -> bool:
    """Return whether ``name`` is a CLI module (see the module docstring)."""
    return _within(name, f'{package}.cli') or (
        _within(name, package) and name.rpartition('.')[2].endswith('_cli'))


def _top(name: str) -> str:
    return name.partition('.')[0]


@dataclass(frozen=True)
class Rule:
    """Modules ``applies`` to must not import what ``forbids`` is true for."""

    text: str
    applies: Callable[[str], bool]
    forbids: Callable[[str], bool]


def rules(package: str = PACKAGE) -> list[Rule]:
    """Return the import rules of the module docstring for ``package``."""
    def under(*subpackages: str) -> Callable[[str], bool]:
        return lambda name: any(_within(name, f'{package}.{sub}') for sub in subpackages)

    def library(*subpackages: str) -> Callable[[str], bool]:
        inside = under(*subpackages)
        return lambda name: inside(name) and not is_cli(name, package)

    def core_forbids(name: str) -> bool:
        allowed = (_top(name) == 'numpy' or _top(name) in sys.stdlib_module_names
                   or name == package or _within(name, f'{package}.core'))
        return not allowed

    return [
        Rule('core imports numpy, the standard library and core only', under('core'),
             core_forbids),
        Rule('vision, bag and the simulators import no ros',
             library('vision', 'bag', *SIMULATORS), under('ros')),
        Rule('vision, bag and the simulators import no cli',
             library('vision', 'bag', *SIMULATORS), lambda name: is_cli(name, package)),
        Rule('bag imports no simulator', library('bag'), under(*SIMULATORS)),
        Rule('ros imports no cli', library('ros'), lambda name: is_cli(name, package)),
        Rule('nothing outside the cli imports it', lambda name: not is_cli(name, package),
             lambda name: is_cli(name, package)),
    ]


def violations(root: Path, package: str = PACKAGE) -> list[Violation]:
    """Return every import of ``package`` (below ``root``) that breaks a rule of :func:`rules`."""
    found = []
    for imported in import_graph(root, package):
        for rule in rules(package):
            if rule.applies(imported.module) and rule.forbids(imported.target):
                found.append(Violation(imported, rule.text))
    return found


def test_package_keeps_its_import_rules() -> None:
    broken = [v for v in violations(REPO)
              if (v.found.module, v.found.target) not in KNOWN_VIOLATIONS]
    assert not broken, 'imports that break the package rules:\n' + '\n'.join(map(str, broken))


def test_known_violations_still_exist() -> None:
    present = {(v.found.module, v.found.target) for v in violations(REPO)}
    gone = sorted(KNOWN_VIOLATIONS - present)
    assert not gone, f'allow-listed imports no longer made; remove from KNOWN_VIOLATIONS: {gone}'


def test_the_graph_sees_the_package() -> None:
    # The checker walks the real sources: core's own imports are in the graph.
    graph = import_graph(REPO)
    assert ('ltmap_ros.core.tree', 'ltmap_ros.core.budget') in {
        (i.module, i.target) for i in graph}
    assert {i.module for i in graph} >= {'ltmap_ros.core.tree', 'ltmap_ros.vision.orb'}


def _write(root: Path, relative: str, text: str) -> None:
    path = root / relative
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding='utf-8')


@pytest.fixture
def fake_package(tmp_path: Path) -> Path:
    """Return a root holding a tiny ``ltmap_ros`` whose imports all keep the rules."""
    for package in ('', 'core', 'vision', 'bag', 'ros', 'cli', 'synth'):
        _write(tmp_path, f'{PACKAGE}/{package}/__init__.py'.replace('//', '/'), '')
    _write(tmp_path, f'{PACKAGE}/core/a.py', 'import math\n\nimport numpy as np\n'
           'from . import b\nfrom .b import thing\n')
    _write(tmp_path, f'{PACKAGE}/core/b.py', 'thing = 1\n')
    _write(tmp_path, f'{PACKAGE}/vision/cam.py', 'from ltmap_ros.core import a\nimport cv2\n')
    _write(tmp_path, f'{PACKAGE}/ros/node.py', 'import rclpy\nfrom ..vision import cam\n')
    _write(tmp_path, f'{PACKAGE}/cli/main.py', 'from ltmap_ros.ros import node\n'
           'from . import other\n')
    _write(tmp_path, f'{PACKAGE}/cli/other.py', '')
    return tmp_path


def test_checker_passes_a_package_that_keeps_the_rules(fake_package: Path) -> None:
    assert violations(fake_package) == []
    targets = {(i.module, i.target) for i in import_graph(fake_package)}
    assert ('ltmap_ros.core.a', 'ltmap_ros.core.b') in targets  # relative, resolved
    assert ('ltmap_ros.ros.node', 'ltmap_ros.vision.cam') in targets


@pytest.mark.parametrize(('relative', 'source', 'line', 'target', 'rule'), [
    ('core/bad.py', 'import math\n\n\ndef f():\n    import rclpy\n', 5, 'rclpy',
     'core imports numpy'),
    ('core/bad.py', 'from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n'
     '    from ltmap_ros.vision import cam\n', 3, 'ltmap_ros.vision.cam', 'core imports numpy'),
    ('vision/bad.py', '"""Doc."""\nfrom ..ros import node\n', 2, 'ltmap_ros.ros.node',
     'import no ros'),
    ('synth/bad.py', 'def f():\n    from ltmap_ros.cli import main\n', 2, 'ltmap_ros.cli.main',
     'import no cli'),
    ('bag/bad.py', 'import ltmap_ros.synth\n', 1, 'ltmap_ros.synth', 'no simulator'),
    ('ros/bad.py', 'import importlib\nimportlib.import_module("ltmap_ros.cli")\n', 2,
     'ltmap_ros.cli', 'ros imports no cli'),
    ('bad.py', 'from ltmap_ros import cli\n', 1, 'ltmap_ros.cli', 'outside the cli'),
])
def test_checker_reports_a_wrong_import_with_file_and_line(
        fake_package: Path, relative: str, source: str, line: int, target: str,
        rule: str) -> None:
    _write(fake_package, f'{PACKAGE}/{relative}', source)
    found = violations(fake_package)
    assert found, f'{relative} breaks a rule, yet nothing was reported'
    reported = [v for v in found if v.found.target == target]
    assert reported, [str(v) for v in found]
    assert {(v.found.path, v.found.line) for v in reported} == {(f'{PACKAGE}/{relative}', line)}
    assert any(rule in v.rule for v in reported), [str(v) for v in reported]
    assert f'{PACKAGE}/{relative}:{line}: ' in str(reported[0])
