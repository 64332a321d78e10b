"""The one exception type that reaches the user as a one-line message."""


class UserError(Exception):
    """Bad input or a bad artefact: the message names the problem and the fix.

    The CLI prints ``error: <message>`` and exits with status 2, without a
    traceback; library callers can catch it like any other exception.
    """
