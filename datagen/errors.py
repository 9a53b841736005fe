"""The one exception type that the command-line entries turn into a single error line.

Raise ``UserError`` for anything a user can fix (bad argument, bad file, bad config); the CLIs
print ``error: <message>`` and exit with status 2, with no traceback. Programming errors keep
their tracebacks.
"""


class UserError(Exception):
    """A problem with the user's input, reported as one line."""
