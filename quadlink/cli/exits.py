"""The exit status of every subcommand."""

EXIT_OK = 0
EXIT_FAILED = 1  # the run itself failed (diverged, limits not met)
EXIT_USAGE = 2  # the user's input was wrong
EXIT_INTERRUPTED = 130  # Ctrl-C, as a shell reports SIGINT
