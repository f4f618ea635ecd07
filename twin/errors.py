"""The one exception type that reaches users."""


class TwinError(Exception):
    """A user-facing problem: bad input, a missing file, a failing tool.

    The message is one line that names the problem and the fix. The CLI prints it as
    ``twin: error: <message>`` and exits with status 2; library callers can catch it.
    """
