"""The one exception type for problems a user can fix (config, input files, command line)."""


class QuadlinkError(Exception):
    """A problem with the user's input. The message is one line that names the file, the
    key and what was expected; the CLI prints it as it is and exits non-zero."""
