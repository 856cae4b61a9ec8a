"""
Declarative parameter specs: every parameter of a node declared once, validated from there.

A :class:`Param` is one parameter: name, type, default, unit, physical range, allowed choices,
array length, read-only flag, description and an optional extra validator. A :class:`Spec` is
the ordered set of one node (or of one part of a node, e.g. the geometry or the plant, which
several nodes share); specs combine with ``+`` and :meth:`Spec.prefixed`. From a spec come:

* :meth:`Spec.validate`: normalised values (floats, tuples, ints) from raw ones, or
  :class:`ParameterError` with the reason (the name, the value, the rule it breaks);
* :meth:`Spec.defaults`: the defaults, the only place they are written;
* :meth:`Spec.yaml`: the default ``ros__parameters`` file of a node (``config/*.yaml`` is
  generated from it and a test checks it);
* :meth:`Spec.markdown`: the README's parameter table;
* through :mod:`fivebar_parameters.ros` (the rclpy binding, node layer): ``declare_parameter``
  with a ``ParameterDescriptor`` carrying the type, the range (FloatingPointRange /
  IntegerRange, shown by ``ros2 param describe``), read-only and the description, and the
  validate-then-apply set-parameters callbacks.

Plain Python, no rclpy: the cores and offline tools validate with the same spec the nodes use
(the way ros2_controllers' generate_parameter_library generates both from one YAML).

Ranges are physical: every number has a finite lower and upper bound, so a 1e308 gain or a
1e-12 link is refused by the spec itself, not by whatever code happens to use the value.
"""

from dataclasses import dataclass, field, replace
import math
from typing import Any, Callable, Dict, Iterable, Mapping, Optional, Tuple

#: Type names of a parameter (those of ROS 2 parameters; arrays with a fixed length).
TYPES = ('bool', 'int', 'float', 'str', 'bool[]', 'int[]', 'float[]', 'str[]')

#: At most this many characters of a refused value go into a reason (a 10^5-element array
#: must not become a megabyte log line).
MAX_VALUE_CHARS = 80


class ParameterError(ValueError):
    """A parameter value (or a set of them) that a spec refuses; the message is the reason."""


def short(value: Any, limit: int = MAX_VALUE_CHARS) -> str:
    """Return ``repr(value)`` cut to ``limit`` characters (for reasons and log lines)."""
    try:
        text = repr(value)
    except Exception:  # noqa: B902  (a repr must never break error reporting)
        text = f'<{type(value).__name__}>'
    return text if len(text) <= limit else text[:limit - 3] + '...'


def plain(value: Any) -> Any:
    """Return a parameter value as plain Python (array.array, numpy arrays, tuples → list)."""
    if hasattr(value, 'tolist'):
        return value.tolist()
    if isinstance(value, tuple):
        return list(value)
    return value


def _infer_type(default: Any) -> str:
    if isinstance(default, bool):
        return 'bool'
    if isinstance(default, int):
        return 'int'
    if isinstance(default, float):
        return 'float'
    if isinstance(default, str):
        return 'str'
    if isinstance(default, (list, tuple)) and default:
        return _infer_type(default[0]) + '[]'
    raise TypeError(f'cannot infer a parameter type from the default {default!r}: give type=')


def _fmt(value: float) -> str:
    return f'{value:g}'


@dataclass(frozen=True)
class Param:
    """
    One parameter. ``min``/``max`` bound a number (each element of a numeric array), inclusive.

    ``choices``: the allowed values of a ``str``/``int`` parameter. ``length``: the exact
    length of an array (None: any length >= 1). ``validator(value)``: an extra check on the
    normalised value; it raises ValueError with the reason. ``read_only``: set at start only
    (a runtime change is refused). ``unit``: SI unit text for the docs ('' for none).
    """

    name: str
    default: Any
    description: str
    unit: str = ''
    min: Optional[float] = None
    max: Optional[float] = None
    choices: Optional[Tuple[Any, ...]] = None
    length: Optional[int] = None
    read_only: bool = False
    validator: Optional[Callable[[Any], None]] = None
    type: str = ''

    def __post_init__(self):
        """Infer the type from the default and check that the default passes the spec."""
        if not self.type:
            object.__setattr__(self, 'type', _infer_type(self.default))
        if self.type not in TYPES:
            raise TypeError(f'parameter {self.name}: unknown type {self.type!r}')
        if self.numeric and (self.min is None or self.max is None) and self.choices is None:
            raise TypeError(f'parameter {self.name}: a number needs a physical range (min, max)')
        if self.min is not None and self.max is not None and not self.min <= self.max:
            raise TypeError(f'parameter {self.name}: min {self.min} > max {self.max}')
        object.__setattr__(self, 'default', self.validate(self.default))

    @property
    def is_array(self) -> bool:
        """Return True for an array type."""
        return self.type.endswith('[]')

    @property
    def element_type(self) -> str:
        """Return the element type ('float' for 'float[]')."""
        return self.type[:-2] if self.is_array else self.type

    @property
    def numeric(self) -> bool:
        """Return True for int/float (and their arrays)."""
        return self.element_type in ('int', 'float')

    def _element(self, value: Any, where: str) -> Any:
        kind = self.element_type
        if kind == 'bool':
            if not isinstance(value, bool):
                raise ParameterError(f'{where} must be true or false, got {short(value)}')
            return value
        if kind == 'str':
            if not isinstance(value, str):
                raise ParameterError(f'{where} must be a string, got {short(value)}')
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f'{where} must be a number, got {short(value)}')
        if kind == 'int':
            if isinstance(value, float):
                if not (math.isfinite(value) and value.is_integer()):
                    raise ParameterError(f'{where} must be an integer, got {short(value)}')
                value = int(value)
        else:
            value = float(value)
            if not math.isfinite(value):
                raise ParameterError(f'{where} must be finite, got {short(value)}')
        unit = f' {self.unit}' if self.unit else ''
        if self.min is not None and value < self.min:
            raise ParameterError(f'{where} must be >= {_fmt(self.min)}{unit}, got {short(value)}')
        if self.max is not None and value > self.max:
            raise ParameterError(f'{where} must be <= {_fmt(self.max)}{unit}, got {short(value)}')
        return value

    def validate(self, value: Any) -> Any:
        """Return the normalised value (arrays as tuples) or raise :class:`ParameterError`."""
        if self.is_array:
            if isinstance(value, (str, bytes)) or not hasattr(value, '__len__'):
                raise ParameterError(f'{self.name} must be a list, got {short(value)}')
            n = len(value)
            if self.length is not None and n != self.length:
                raise ParameterError(f'{self.name} must have {self.length} elements, got {n}')
            if n == 0:
                raise ParameterError(f'{self.name} must not be empty')
            out = tuple(self._element(v, f'{self.name}[{i}]') for i, v in enumerate(value))
        else:
            out = self._element(value, self.name)
        if self.choices is not None and out not in self.choices:
            raise ParameterError(f'{self.name} must be one of {list(self.choices)}, '
                                 f'got {short(out)}')
        if self.validator is not None:
            try:
                self.validator(out)
            except ParameterError:
                raise
            except (ValueError, TypeError) as error:
                raise ParameterError(f'{self.name}: {error}') from None
        return out

    def describe(self) -> str:
        """Return the description with unit, range and choices (the ROS descriptor text)."""
        parts = [self.description]
        if self.unit:
            parts.append(f'[{self.unit}]')
        if self.choices is not None:
            parts.append('one of ' + ', '.join(str(c) for c in self.choices))
        elif self.numeric:
            parts.append(f'range [{_fmt(self.min)}, {_fmt(self.max)}]')
        if self.read_only:
            parts.append('(read at start only)')
        return ' '.join(parts)


@dataclass(frozen=True)
class Spec:
    """
    The parameters of one node (or one shared part), in declaration order.

    ``checks``: functions of the full normalised value dict that raise ValueError for a
    combination no single range can express (e.g. joint limit min < max).
    """

    params: Tuple[Param, ...]
    checks: Tuple[Callable[[Mapping[str, Any]], None], ...] = field(default=())

    def __post_init__(self):
        """Refuse duplicate names and check that the defaults pass the cross checks."""
        names = [p.name for p in self.params]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise TypeError(f'parameters declared twice: {dupes}')
        self.validate(self.defaults())

    # ------------------------------------------------------------------ structure
    def __add__(self, other: 'Spec') -> 'Spec':
        """Return the union of two specs (names must not overlap)."""
        return Spec(self.params + other.params, self.checks + other.checks)

    def __contains__(self, name: str) -> bool:
        """Return True if the spec declares ``name``."""
        return any(p.name == name for p in self.params)

    def __getitem__(self, name: str) -> Param:
        """Return the parameter called ``name`` (KeyError if none)."""
        for p in self.params:
            if p.name == name:
                return p
        raise KeyError(name)

    def __iter__(self):
        """Iterate over the parameters."""
        return iter(self.params)

    def __len__(self) -> int:
        """Return the number of parameters."""
        return len(self.params)

    @property
    def names(self) -> Tuple[str, ...]:
        """Return the parameter names in order."""
        return tuple(p.name for p in self.params)

    def prefixed(self, prefix: str) -> 'Spec':
        """Return the spec with every name as ``prefix.name`` (checks see the short names)."""
        n = len(prefix) + 1

        def lift(check):
            return lambda values: check({k[n:]: v for k, v in values.items()
                                         if k.startswith(prefix + '.')})
        return Spec(tuple(replace(p, name=f'{prefix}.{p.name}') for p in self.params),
                    tuple(lift(c) for c in self.checks))

    def select(self, names: Iterable[str]) -> 'Spec':
        """Return the sub-spec of ``names`` (no cross checks)."""
        wanted = set(names)
        return Spec(tuple(p for p in self.params if p.name in wanted))

    def with_defaults(self, **defaults: Any) -> 'Spec':
        """Return the spec with other defaults for some parameters (e.g. a node's mode)."""
        unknown = set(defaults) - set(self.names)
        if unknown:
            raise KeyError(f'no such parameters: {sorted(unknown)}')
        return Spec(tuple(replace(p, default=defaults[p.name]) if p.name in defaults else p
                          for p in self.params), self.checks)

    # ------------------------------------------------------------------ values
    def defaults(self) -> Dict[str, Any]:
        """Return {name: default}."""
        return {p.name: p.default for p in self.params}

    def validate(self, values: Mapping[str, Any], base: Optional[Mapping[str, Any]] = None,
                 partial: bool = False) -> Dict[str, Any]:
        """
        Return the full normalised values: ``base`` (default: the defaults) updated by ``values``.

        Unknown names, a value outside its parameter's rule or a combination refused by a
        cross check raise :class:`ParameterError` with the reason; nothing is returned then.
        ``partial``: ignore names of other specs (for a node whose parameters span several).
        """
        out = dict(self.defaults() if base is None else base)
        for name, value in values.items():
            if name not in self:
                if partial:
                    continue
                raise ParameterError(f'unknown parameter {name!r}')
            out[name] = self[name].validate(value)
        for check in self.checks:
            try:
                check(out)
            except ParameterError:
                raise
            except (ValueError, TypeError) as error:
                raise ParameterError(str(error)) from None
        return out

    # ------------------------------------------------------------------ documents
    def yaml(self, header: str = '', node: str = '/**') -> str:
        """Return the default parameter file (``node: ros__parameters:``), one line each."""
        lines = [f'# {line}'.rstrip() for line in header.splitlines()]
        lines += [f'{node}:', '  ros__parameters:']
        for p in self.params:
            value = yaml_value(p.default)
            comment = p.describe()
            lines.append(f'    {p.name}: {value}  # {comment}')
        return '\n'.join(lines) + '\n'

    def markdown(self) -> str:
        """Return the parameter table (markdown): name, type, default, unit, range, meaning."""
        rows = ['| parameter | type | default | unit | range | description |',
                '| --- | --- | --- | --- | --- | --- |']
        for p in self.params:
            if p.choices is not None:
                rng = ', '.join(f'`{c}`' for c in p.choices)
            elif p.numeric:
                rng = f'[{_fmt(p.min)}, {_fmt(p.max)}]'
            else:
                rng = ''
            desc = p.description + (' (read-only)' if p.read_only else '')
            rows.append(f'| `{p.name}` | {p.type} | `{yaml_value(p.default)}` | {p.unit} | '
                        f'{rng} | {desc.replace("|", "/")} |')
        return '\n'.join(rows) + '\n'


def yaml_value(value: Any) -> str:
    """Return ``value`` as YAML flow text that reads back as the same type (floats as floats)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        text = repr(value)
        mantissa, e, exponent = text.partition('e')
        if '.' not in mantissa:  # YAML 1.1 (PyYAML, rcl) reads 1e-05 as a string, 1.0e-05 not
            mantissa += '.0'
        return mantissa + e + exponent
    if isinstance(value, str):
        plain = value and value.strip() == value and not any(c in value for c in ':#[]{},\'"') \
            and value.lower() not in ('true', 'false', 'yes', 'no', 'on', 'off', 'null', '~')
        try:
            float(value)
            plain = False
        except ValueError:
            pass
        return value if plain else "'" + value.replace("'", "''") + "'"
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(yaml_value(v) for v in value) + ']'
    raise TypeError(f'no YAML form for {value!r}')
