"""Tests of the declarative parameter spec (no ROS)."""

import math

from fivebar_parameters.spec import Param, ParameterError, plain, short, Spec, yaml_value
import pytest
import yaml


def _spec():
    def ordered(values):
        if values['lo'] >= values['hi']:
            raise ValueError(f'lo must be < hi, got {values["lo"]} >= {values["hi"]}')
    return Spec((
        Param('gain', 0.5, 'a gain', unit='N·m/rad', min=0.0, max=10.0),
        Param('count', 3, 'a count', min=1, max=100),
        Param('mode', 'a', 'a mode', choices=('a', 'b')),
        Param('flag', True, 'a flag'),
        Param('pair', (1.0, 2.0), 'a pair', unit='m', min=-5.0, max=5.0, length=2),
        Param('name', 'base', 'a name', validator=lambda v: None if v.strip() else
              (_ for _ in ()).throw(ValueError('must not be blank'))),
        Param('lo', 0.0, 'lower', min=-1.0, max=1.0),
        Param('hi', 0.5, 'upper', min=-1.0, max=1.0),
    ), checks=(ordered,))


def test_defaults_are_normalised_and_validated():
    spec = _spec()
    d = spec.defaults()
    assert d['pair'] == (1.0, 2.0) and d['gain'] == 0.5 and d['count'] == 3
    assert spec.validate({}) == d
    assert spec.names[0] == 'gain' and 'mode' in spec and len(spec) == 8


@pytest.mark.parametrize('changes, fragment', [
    ({'gain': 1e308}, 'gain must be <= 10'),
    ({'gain': -1.0}, 'gain must be >= 0'),
    ({'gain': math.nan}, 'gain must be finite'),
    ({'gain': math.inf}, 'gain must be finite'),
    ({'gain': True}, 'gain must be a number'),
    ({'gain': 'abc'}, 'gain must be a number'),
    ({'gain': [1.0]}, 'gain must be a number'),
    ({'count': 2.5}, 'count must be an integer'),
    ({'count': 0}, 'count must be >= 1'),
    ({'mode': 'c'}, "mode must be one of ['a', 'b']"),
    ({'flag': 1}, 'flag must be true or false'),
    ({'pair': [1.0]}, 'pair must have 2 elements'),
    ({'pair': 1.0}, 'pair must be a list'),
    ({'pair': [1.0, 9.0]}, 'pair[1] must be <= 5'),
    ({'name': '  '}, 'name: must not be blank'),
    ({'lo': 0.9}, 'lo must be < hi'),
    ({'nope': 1}, "unknown parameter 'nope'"),
])
def test_refusals_name_the_parameter_and_the_rule(changes, fragment):
    spec = _spec()
    with pytest.raises(ParameterError, match=None) as info:
        spec.validate(changes)
    assert fragment in str(info.value)


def test_validate_on_a_base_changes_only_what_is_given_and_partial_ignores_others():
    spec = _spec()
    base = spec.validate({'gain': 2})
    assert base['gain'] == 2.0 and isinstance(base['gain'], float)
    out = spec.validate({'count': 7, 'other.node.param': 1}, base=base, partial=True)
    assert out['gain'] == 2.0 and out['count'] == 7


def test_a_refused_value_does_not_leak_a_huge_repr():
    spec = _spec()
    with pytest.raises(ParameterError) as info:
        spec.validate({'pair': list(range(100000))})
    assert len(str(info.value)) < 200
    assert len(short(list(range(100000)))) <= 80


def test_param_needs_a_physical_range_and_a_valid_default():
    with pytest.raises(TypeError, match='physical range'):
        Param('k', 1.0, 'no range')
    with pytest.raises(ParameterError):
        Param('k', 20.0, 'default outside', min=0.0, max=10.0)
    with pytest.raises(TypeError, match='declared twice'):
        Spec((Param('a', True, 'x'), Param('a', False, 'y')))


def test_combination_prefix_select_and_other_defaults():
    spec = _spec()
    plant = Spec((Param('mass', 0.01, 'mass', unit='kg', min=1e-4, max=5.0),))
    both = spec + plant.prefixed('plant')
    assert 'plant.mass' in both and both['plant.mass'].default == 0.01
    assert both.select(['gain']).names == ('gain',)
    assert spec.with_defaults(mode='b').defaults()['mode'] == 'b'
    with pytest.raises(ParameterError, match='lo must be < hi'):
        spec.prefixed('x').validate({'x.lo': 0.8})


def test_yaml_reads_back_as_the_defaults_with_their_types():
    spec = _spec()
    data = yaml.safe_load(spec.yaml('header line'))
    values = data['/**']['ros__parameters']
    assert spec.validate(values) == spec.defaults()
    assert isinstance(values['gain'], float) and isinstance(values['count'], int)
    assert values['pair'] == [1.0, 2.0]


@pytest.mark.parametrize('value', [1.0, 0.1, 1e-300, -2.5, 3, True, 'a:b', 'true', '12', 'x y',
                                   "it's", (1.0, 2.0), ('a', 'b')])
def test_yaml_value_round_trips(value):
    back = yaml.safe_load(f'v: {yaml_value(value)}')['v']
    assert back == (list(value) if isinstance(value, tuple) else value)
    assert type(back) is (list if isinstance(value, tuple) else type(value))


def test_markdown_table_has_one_row_per_parameter_with_range_and_unit():
    spec = _spec()
    table = spec.markdown().splitlines()
    assert len(table) == 2 + len(spec)
    row = next(line for line in table if line.startswith('| `gain`'))
    assert '[0, 10]' in row and 'N·m/rad' in row and '`0.5`' in row
    assert '`a`, `b`' in next(line for line in table if line.startswith('| `mode`'))


def test_describe_carries_unit_range_and_read_only():
    p = Param('l1', 0.08, 'link', unit='m', min=0.005, max=1.0, read_only=True)
    text = p.describe()
    assert '[m]' in text and 'range [0.005, 1]' in text and 'read at start only' in text


def test_plain():
    import array
    assert plain(array.array('d', [1.0, 2.0])) == [1.0, 2.0]
    assert plain((1, 2)) == [1, 2] and plain(3) == 3
