"""Input checks shared by the functional core (no ROS): "a finite number", "one log line"."""

import math


def finite_number(value, name, minimum=None, strict=False, integer=False):
    """
    Return ``value`` as a float (an int with ``integer``), or raise ValueError naming ``name``.

    Rejects bools, strings, None, NaN and ±inf; with ``minimum`` also values below it (or equal
    to it with ``strict``); with ``integer`` values with a fractional part.
    """
    if isinstance(value, (bool, str, bytes)) or value is None:
        raise ValueError(f'{name}: expected a finite number, got {value!r}')
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f'{name}: expected a finite number, got {value!r}') from None
    if not math.isfinite(number):
        raise ValueError(f'{name}: expected a finite number, got {value!r}')
    if integer:
        if number != int(number):
            raise ValueError(f'{name}: expected an integer, got {value!r}')
        number = int(number)
    if minimum is not None and (number < minimum or (strict and number == minimum)):
        raise ValueError(f'{name}: expected a number {">" if strict else ">="} {minimum}, '
                         f'got {value!r}')
    return number


def one_line(exc, plain_types=(ValueError,), limit=300):
    """
    Return an exception as one log line of at most ``limit`` characters.

    The message's whitespace is collapsed; the exception's type name goes in front unless it is
    one of ``plain_types`` (errors whose message already says everything, e.g. a refused
    value); a DAQmx ``error_code`` attribute is appended when the message does not carry it.
    """
    text = ' '.join(str(exc).split())
    code = getattr(exc, 'error_code', None)
    if code is not None and str(code) not in text:
        text = f'{text} (DAQmx error {code})'.strip()
    if not (isinstance(exc, plain_types) and text):
        text = f'{type(exc).__name__}: {text}' if text else type(exc).__name__
    return text if len(text) <= limit else text[:limit - 3] + '...'
