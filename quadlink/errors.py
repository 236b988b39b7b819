"""The one exception type for problems a user can fix (config, input files, command line)."""


class QuadlinkError(Exception):
    """A problem with the user's input. The message is one line that names the file, the
    key and what was expected; the CLI prints it as it is and exits non-zero."""


class FlightError(QuadlinkError):
    """The flight cannot go on (a vehicle does not answer, refuses a command, fails a
    pre-flight check). One line naming the vehicle, its link and what went wrong."""
