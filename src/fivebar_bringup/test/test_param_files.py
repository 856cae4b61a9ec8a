"""
The default parameter files and the README tables equal what the specs say.

A default lives in one place, the node's spec; ``config/*.yaml`` and the README's tables are
generated from it (``scripts/generate_params.py``). Override files hold declared parameters
with valid values only.
"""

from pathlib import Path

from fivebar_bringup import param_files
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[3]


def _values(path):
    data = yaml.safe_load(Path(path).read_text(encoding='utf-8'))
    assert isinstance(data, dict) and data, path
    out = {}
    for node, body in data.items():
        assert 'ros__parameters' in body, (path, node)
        out.update(body['ros__parameters'])
    return out


@pytest.mark.parametrize('package, name, ref', param_files.DEFAULT_FILES,
                         ids=[f'{p}/{n}' for p, n, _ in param_files.DEFAULT_FILES])
def test_default_file_is_the_spec(package, name, ref):
    path = ROOT / 'src' / package / name
    assert path.exists(), f'{path} is missing: run scripts/generate_params.py'
    spec = param_files.load(ref)
    values = _values(path)
    assert list(values) == list(spec.names), 'run scripts/generate_params.py'
    assert spec.validate(values) == spec.defaults()
    assert path.read_text(encoding='utf-8') == param_files.render_default_file(path, ref), \
        f'{name} differs from {ref}: run scripts/generate_params.py'


@pytest.mark.parametrize('package, name, refs', param_files.OVERRIDE_FILES,
                         ids=[f'{p}/{n}' for p, n, _ in param_files.OVERRIDE_FILES])
def test_override_file_sets_declared_parameters_to_valid_values(package, name, refs):
    specs = [param_files.load(ref) for ref in refs]
    values = _values(ROOT / 'src' / package / name)
    unknown = [k for k in values if not any(k in spec for spec in specs)]
    assert not unknown, f'{name}: parameters no node declares: {unknown}'
    for spec in specs:
        spec.validate({k: v for k, v in values.items() if k in spec})


def test_readme_tables_are_generated_from_the_specs():
    text = (ROOT / 'README.md').read_text(encoding='utf-8')
    assert param_files.BEGIN in text and param_files.END in text
    assert param_files.replace_readme_tables(text) == text, \
        'README parameter tables differ from the specs: run scripts/generate_params.py'


def test_default_files_are_installed_with_their_packages():
    for package, name, _ in param_files.DEFAULT_FILES:
        setup = (ROOT / 'src' / package / 'setup.py').read_text(encoding='utf-8')
        assert "share_files('config', '*.yaml')" in setup, package
