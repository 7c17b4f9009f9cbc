"""Errors that the command line reports as one line and exit code 2."""


class InputError(ValueError):
    """Bad user input (a file, a folder, an option): the message names what is wrong and where."""
