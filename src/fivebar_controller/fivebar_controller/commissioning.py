"""
The commissioning gate of closed-loop control (control core, no rclpy).

``ros2 run fivebar_bringup commission`` writes its result to a YAML file (default
:data:`DEFAULT_FILE`): whether it passed, when, the DAQ wiring parameters it checked and its
findings. With ``require_commissioning: true`` (the rig's launch file sets it; the spec's
default is false, i.e. waived, as the simulated sessions run) the controller refuses to
activate unless :func:`check_commissioning` accepts that file, and says why in one line.
"""

import datetime
import math
import os
from typing import Optional, Tuple

import yaml

#: Where ``commission`` writes its result and the controller looks for it by default.
DEFAULT_FILE = '~/.ros/fivebar/commissioning.yaml'
#: The format marker and version of a result file.
FORMAT_KEY = 'fivebar_commissioning'
FORMAT_VERSION = 1
#: How to get a passing file (the end of every refusal).
HOW = ('run `ros2 run fivebar_bringup commission` with the device at home, or set '
       'require_commissioning false to waive the check')


def expand(path: str) -> str:
    """Return ``path`` with ``~`` and environment variables expanded (empty: the default)."""
    return os.path.expandvars(os.path.expanduser(path or DEFAULT_FILE))


def check_commissioning(path: str = DEFAULT_FILE, max_age_days: Optional[float] = None,
                        now: Optional[datetime.datetime] = None) -> Tuple[bool, str]:
    """
    Return (ok, one-line reason) for the commissioning result at ``path``.

    ok only for a readable result file of this format that says ``passed: true``; with
    ``max_age_days``, also not older than that. The reason names the file and, for a failed
    run, its diagnosis.
    """
    full = expand(path)
    try:
        with open(full, encoding='utf-8') as stream:
            data = yaml.safe_load(stream)
    except FileNotFoundError:
        return False, f'no commissioning result at {full}: {HOW}'
    except (OSError, yaml.YAMLError) as exc:
        text = ' '.join(str(exc).split())[:200]
        return False, f'commissioning result {full} is unreadable ({text}): {HOW}'
    if not isinstance(data, dict) or data.get(FORMAT_KEY) != FORMAT_VERSION:
        return False, (f'{full} is not a commissioning result (no {FORMAT_KEY}: '
                       f'{FORMAT_VERSION}): {HOW}')
    date = str(data.get('date', ''))
    if data.get('passed') is not True:
        diagnosis = ' '.join(str(data.get('diagnosis', 'no diagnosis')).split())[:300]
        return False, f'commissioning failed ({date}): {diagnosis}; fix it, then {HOW}'
    if max_age_days is not None:
        try:
            when = datetime.datetime.fromisoformat(date)
        except ValueError:
            return False, f'commissioning result {full} has no valid date ({date!r}): {HOW}'
        now = now or datetime.datetime.now(datetime.timezone.utc)
        if when.tzinfo is None:
            when = when.replace(tzinfo=datetime.timezone.utc)
        age = (now - when).total_seconds() / 86400.0
        if not math.isfinite(age) or age > max_age_days:
            return False, (f'commissioning result {full} is {age:.1f} days old (more than '
                           f'{max_age_days:g}): {HOW}')
    node = data.get('daq_node', '')
    return True, f'commissioning passed ({date}{", " + str(node) if node else ""}; {full})'
