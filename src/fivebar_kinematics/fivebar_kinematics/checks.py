"""Input checks shared by the functional core (no ROS): number, short array, one log line."""

import math

#: At most this many characters of a value go into a reason or a log line.
MAX_REPR_CHARS = 80


def finite_number(value, name, minimum=None, strict=False, integer=False):
    """
    Return ``value`` as a float (an int with ``integer``), or raise ValueError naming ``name``.

    Rejects bools, strings, None, NaN and ±inf; with ``minimum`` also values below it (or equal
    to it with ``strict``); with ``integer`` values with a fractional part.
    """
    if isinstance(value, (bool, str, bytes)) or value is None:
        raise ValueError(f'{name}: expected a finite number, got {short_repr(value)}')
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f'{name}: expected a finite number, got {short_repr(value)}') from None
    if not math.isfinite(number):
        raise ValueError(f'{name}: expected a finite number, got {short_repr(value)}')
    if integer:
        if number != int(number):
            raise ValueError(f'{name}: expected an integer, got {short_repr(value)}')
        number = int(number)
    if minimum is not None and (number < minimum or (strict and number == minimum)):
        raise ValueError(f'{name}: expected a number {">" if strict else ">="} {minimum}, '
                         f'got {short_repr(value)}')
    return number


def short_repr(value, limit=MAX_REPR_CHARS):
    """
    Return ``repr(value)`` cut to ``limit`` characters (for reasons and log lines).

    A long list or string is not rendered whole first: only its first elements (characters)
    are, so the cost does not grow with the value's size.
    """
    try:
        if isinstance(value, (str, bytes)) and len(value) > limit:
            value = value[:limit]
        elif isinstance(value, (list, tuple)) and len(value) > limit:
            value = list(value[:limit])
        elif hasattr(value, 'tolist') and hasattr(value, '__len__') and len(value) > limit:
            value = list(value[:limit])
        text = repr(value)
    except Exception:  # noqa: B902  (a repr must never break error reporting)
        text = f'<{type(value).__name__}>'
    return text if len(text) <= limit else text[:limit - 3] + '...'


def check_length(value, name, limit):
    """
    Return ``len(value)``, or raise ValueError naming ``name`` when it exceeds ``limit``.

    Only ``len()`` is called (O(1) for lists, tuples, ``array.array`` and numpy arrays), so an
    oversized message is refused before any element is converted. A value without a length
    (None, a number) is refused too.
    """
    try:
        n = len(value)
    except TypeError:
        raise ValueError(f'{name}: expected an array, got {short_repr(value)}') from None
    if n > limit:
        raise ValueError(f'{name} has {n} elements, more than the {limit} accepted')
    return n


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
