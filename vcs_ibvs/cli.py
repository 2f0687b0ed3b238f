"""What every console script shares on its command line: usage errors in one line, no ROS."""

import argparse
import math

EXIT_USAGE = 2  # argparse's exit code of a usage error, and a node's for a refused setting


class ArgumentParser(argparse.ArgumentParser):
    """An argparse parser whose usage errors are one line: ``<prog>: <error> (see --help)``."""

    def error(self, message):
        """Print the error on one line and exit 2 (argparse prints the usage above it)."""
        self.exit(EXIT_USAGE, f"{self.prog}: {' '.join(message.split())} (see --help)\n")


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
