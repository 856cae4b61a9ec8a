"""
System identification of the five-bar from a recorded session (offline, no rclpy).

The file format first: :func:`write_identified` writes a ROS parameter file that
fake_hardware_node loads (``/**: ros__parameters: plant.<name>: value``, the names of
``fivebar_dynamics.params.PLANT_SPEC``), :func:`load_identified` reads one back into
``PlantParams`` (what the gain tuning starts from).
"""

import math
from pathlib import Path

from fivebar_dynamics.params import PLANT_SPEC
from fivebar_dynamics.plant import PlantParams
import yaml

#: The key prefix of the plant parameters in a params file.
PREFIX = 'plant.'


class IdentificationError(ValueError):
    """A session that cannot be identified, or a bad parameter file; one line, the reason."""


def _plain(value):
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return float(value)  # every plant parameter is a double (an int would be refused by ROS)


def plant_param_dict(params: PlantParams):
    """Return ``{'plant.<name>': value}`` for every PLANT_SPEC parameter of ``params``."""
    values = params.to_dict()
    return {PREFIX + p.name: _plain(values[p.name]) for p in PLANT_SPEC}


def write_identified(path, params: PlantParams, header_lines=(), extra=None):
    """
    Write ``params`` as a fake_hardware_node parameter file at ``path`` (returns the Path).

    ``header_lines`` become ``#`` comments on top; ``extra`` (a dict, optional) is appended as a
    commented YAML block (ROS reads only ``/**``; a second top-level key would be a node name
    without parameters to it).
    """
    path = Path(path)
    doc = {'/**': {'ros__parameters': plant_param_dict(params)}}
    text = ''.join(f'# {line}\n' for line in header_lines)
    text += yaml.safe_dump(doc, sort_keys=False, allow_unicode=True, width=99,
                           default_flow_style=None)
    if extra:
        block = yaml.safe_dump({'identification': extra}, sort_keys=False, allow_unicode=True,
                               width=95, default_flow_style=None)
        text += ''.join(f'# {line}\n' for line in block.splitlines())
    path.write_text(text, encoding='utf-8')
    return path


def load_identified(path) -> PlantParams:
    """
    Return the PlantParams of a params file written by ``identify`` (or any ``plant.*`` file).

    Reads the ``plant.*`` keys under ``/**`` (or any node name) ``ros__parameters``; keys not
    given keep their defaults. IdentificationError (one line) for a missing or malformed file,
    an unknown ``plant.*`` name or a value outside its range.
    """
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text(encoding='utf-8'))
    except OSError as exc:
        raise IdentificationError(f'{path}: cannot read ({exc.strerror or exc})') from None
    except yaml.YAMLError as exc:
        raise IdentificationError(f'{path}: not YAML ({" ".join(str(exc).split())})') from None
    if not isinstance(doc, dict):
        raise IdentificationError(f'{path}: not a ROS parameter file (no mapping)')
    values = {}
    for node, body in doc.items():
        if not isinstance(body, dict) or not isinstance(body.get('ros__parameters'), dict):
            continue
        for key, value in body['ros__parameters'].items():
            if isinstance(key, str) and key.startswith(PREFIX):
                values[key[len(PREFIX):]] = value
    if not values:
        raise IdentificationError(f'{path}: no plant.* parameters under ros__parameters')
    for name, value in values.items():
        if isinstance(value, list):
            values[name] = tuple(value)
    try:
        return PlantParams.from_dict(values)
    except (TypeError, ValueError) as exc:
        raise IdentificationError(f'{path}: {exc}') from None


def _finite(x):
    return x is not None and math.isfinite(x)
