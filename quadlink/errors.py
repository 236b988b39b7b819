"""The one exception type for problems a user can fix (config, input files, command line)."""


class QuadlinkError(Exception):
    """A problem with the user's input. The message is one line that names the file, the
    key and what was expected; the CLI prints it as it is and exits non-zero."""


class FlightError(QuadlinkError):
    """The flight cannot go on (a vehicle does not answer, refuses a command, fails a
    pre-flight check). One line naming the vehicle, its link and what went wrong."""


MAX_LINE = 400  # characters: an error is read on one terminal line or two


def one_line(exc: BaseException) -> str:
    """The message as one bounded line: whatever a file put into it (a name with a newline
    or an escape sequence, a long list) cannot spread over the terminal."""
    text = "".join(c if c.isprintable() else "?" for c in " ".join(str(exc).split()))
    return text if len(text) <= MAX_LINE else text[: MAX_LINE - 3] + "..."
