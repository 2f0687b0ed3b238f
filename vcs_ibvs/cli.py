"""
One command-line style for every console script: plain help, one way to show defaults.

Usage errors are one line, ``<prog>: error: <message> (see --help)``, exit 2 (argparse's
code); a refusal at run time is one line, ``<prog>: <message>``, exit 1. No ROS import.
"""

import argparse
import math
import re
import sys

EXIT_USAGE = 2  # argparse's exit code of a usage error, and a node's for a refused setting
EXIT_REFUSED = 1  # a tool's exit code when it refused to go on at run time (one line said why)

_ROLE = re.compile(r':[a-z]+:`~?([^`]+)`')  # :func:`name` (Sphinx roles)
_LITERAL = re.compile(r'``(.+?)``|`([^`]+)`', re.S)
_SCRIPT = re.compile(r'^(?:Console script|Node) [^:]+:\s*(.)', re.S)


class UsageError(ValueError):
    """A wrong argument found after parsing (against the input it names): exit 2, not 1."""


def plain(text):
    """
    Return a docstring line as help text: no reST markup, no leading 'Console script X:'.

    ``x`` and :func:`x` become x; the program's name is in the usage line above already.
    """
    if not text:
        return text
    text = _LITERAL.sub(lambda m: m.group(1) or m.group(2), _ROLE.sub(r'\1', text))
    return _SCRIPT.sub(lambda m: m.group(1).upper(), text.strip(), count=1)


def shown(value):
    """Return a default as it is typed on the command line (a list: its items, spaced)."""
    if isinstance(value, (list, tuple)):
        return ' '.join(shown(v) for v in value)
    if isinstance(value, float):
        return f'{value:g}'
    return str(value)


class HelpFormatter(argparse.HelpFormatter):
    """
    Help in plain text with every default shown one way: ``(default: X)`` at the end.

    A default is added to an option whose help does not speak of its default already and
    whose default is something (not None, '', [] or a flag's False).
    """

    def _get_help_string(self, action):
        text = plain(action.help) or ''
        default = action.default
        if (action.help is argparse.SUPPRESS or 'default' in text or
                default in (None, '', argparse.SUPPRESS) or default == [] or
                isinstance(default, bool) or action.nargs == 0 or
                not (action.option_strings or action.nargs in ('?', '*'))):
            return text
        return f"{text} (default: {shown(default).replace('%', '%%')})"


def usage_error(prog, message):
    """Print the one line of a usage error and return its exit code (2)."""
    print(f"{prog}: error: {' '.join(str(message).split())} (see --help)", file=sys.stderr)
    return EXIT_USAGE


def refuse(prog, message):
    """Print the one line of a refusal at run time (``<prog>: <message>``); return 1."""
    print(f"{prog}: {' '.join(str(message).split())}", file=sys.stderr)
    return EXIT_REFUSED


class ArgumentParser(argparse.ArgumentParser):
    """An argparse parser of that style; its subcommands' parsers are of it too."""

    def __init__(self, *args, description=None, **kwargs):
        """Take argparse's arguments; the description and help texts are made plain."""
        kwargs.setdefault('formatter_class', HelpFormatter)
        super().__init__(*args, description=plain(description), **kwargs)

    def error(self, message):
        """Print the error on one line, without the usage argparse prints, and exit 2."""
        self.exit(usage_error(self.prog, message))


def number(low=None, above=None, integer=False, high=None):
    """
    Return an argparse ``type``: a finite number, ``>= low`` or ``> above`` (None: unbounded).

    ``high``: and at most this.

    With ``integer`` a whole number. A refusal names the value and what is allowed; argparse
    adds the option (``argument --seconds: must be a number > 0, got '-1'``).
    """
    kind = 'an integer' if integer else 'a number'
    rule = kind + (f' >= {low:g}' if low is not None else f' > {above:g}'
                   if above is not None else '')
    if high is not None:
        rule += (' and' if low is not None or above is not None else '') + f' <= {high:g}'

    def parse(text):
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            value = None
        if value is None or not math.isfinite(value) or (low is not None and value < low) or \
                (above is not None and value <= above) or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f'must be {rule}, got {text!r}')
        return value
    parse.__name__ = kind.split()[-1]  # argparse names the type by it in some messages
    return parse


def niceness(text):
    """Parse a process priority option: ``idle`` (Linux SCHED_IDLE) or a niceness 0-19."""
    if text == 'idle':
        return text
    try:
        return number(low=0, high=19, integer=True)(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"must be 'idle' or an integer 0-19, got {text!r}") \
            from None


def checked(check):
    """
    Return an argparse ``type`` from a ``declare`` check: one rule for parameter and option.

    ``check(text)`` raises ValueError('<what is allowed>') for a refused value.
    """
    def parse(text):
        try:
            check(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f'must be {exc}, got {text!r}') from None
        return text
    parse.__name__ = check.__name__
    return parse
