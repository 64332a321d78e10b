"""The one exception type that reaches the user as a one-line message."""


class UserError(Exception):
    """Bad input or a bad artefact: the message names the problem and the fix.

    The CLI prints ``error: <message>`` and exits with status 2, without a
    traceback; library callers can catch it like any other exception.
    """


_interrupted = False


def request_interrupt() -> None:
    """Record a Ctrl-C, so that long loops raise it at their next safe point.

    Python drops a ``KeyboardInterrupt`` that lands in a ``__del__`` or a callback
    ("Exception ignored in ..."); the CLI's SIGINT handler records it here as well,
    and :func:`raise_if_interrupted` raises it again where nothing can swallow it.
    """
    global _interrupted
    _interrupted = True


def raise_if_interrupted() -> None:
    if _interrupted:
        raise KeyboardInterrupt
