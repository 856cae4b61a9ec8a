"""
The layering contracts of the workspace (import-linter), and that they cover every module.

The contracts are in ``layers.importlinter`` beside this file (readable, and runnable by hand
with ``lint-imports --config``). Imports inside functions count too.
"""

import configparser
import importlib.util
from pathlib import Path
import pkgutil
import subprocess
import sys

CONFIG = Path(__file__).resolve().parent / 'layers.importlinter'


def _config():
    parser = configparser.ConfigParser()
    parser.read(CONFIG)
    return parser


def _lines(value):
    return [line.strip() for line in value.splitlines() if line.strip()]


def test_import_linter_contracts_hold():
    proc = subprocess.run(
        [sys.executable, '-c', 'import sys; from importlinter.cli import lint_imports_command; '
         'sys.exit(lint_imports_command())', str(CONFIG), '--no-cache'],
        capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'Contracts: ' in proc.stdout and ' broken' in proc.stdout, proc.stdout
    assert '0 broken' in proc.stdout, proc.stdout


def _modules(package):
    spec = importlib.util.find_spec(package)
    assert spec is not None and spec.submodule_search_locations, package
    names = {package}
    for info in pkgutil.walk_packages(spec.submodule_search_locations, package + '.'):
        names.add(info.name)
    return names


def test_every_module_is_named_by_a_contract():
    config = _config()
    roots = _lines(config['importlinter']['root_packages'])
    sources = set()
    for section in config.sections():
        if section.startswith('importlinter:contract:'):
            sources.update(_lines(config[section].get('source_modules', '')))
    missing = []
    for root in roots:
        for module in sorted(_modules(root)):
            if module == root and module not in sources:
                continue  # the package's __init__ (a docstring)
            covered = any(module == s or module.startswith(s + '.') for s in sources)
            if not covered:
                missing.append(module)
    assert not missing, ('modules in no layer of layers.importlinter (add each to the contract '
                         f'of its layer): {missing}')


def test_no_core_module_imports_rclpy_in_its_source():
    """A plain-text double check of the contracts' most important rule."""
    config = _config()
    core = []
    for name in ('model', 'control-core', 'hardware-core', 'analysis'):
        core += _lines(config[f'importlinter:contract:{name}']['source_modules'])
    offenders = []
    for root in core:
        spec = importlib.util.find_spec(root)
        assert spec is not None, f'{root} (named in layers.importlinter) does not exist'
        for module in _modules(root) if spec.submodule_search_locations else [root]:
            origin = importlib.util.find_spec(module).origin
            text = Path(origin).read_text(encoding='utf-8')
            if 'import rclpy' in text or 'from rclpy' in text:
                offenders.append(module)
    assert not offenders, offenders
