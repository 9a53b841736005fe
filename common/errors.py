"""The one exception type that the command-line entries turn into a single error line, and that entry.

Raise ``UserError`` for anything a user can fix (bad argument, bad file, bad config); the CLIs
print ``error: <message>`` and exit with status 2, with no traceback. Programming errors keep
their tracebacks.
"""


class UserError(Exception):
    """A problem with the user's input, reported as one line."""


def run_cli(parser, argv: list[str] | None = None) -> int:
    """Parses ``argv`` with ``parser`` and calls the chosen subcommand's ``func``; returns the exit status.

    The status is what ``func`` returns (None: 0). A ``UserError`` prints ``error: <message>`` on
    stderr and gives 2; Ctrl-C gives 130.
    """
    import sys

    args = parser.parse_args(argv)
    try:
        rc = args.func(args)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)
