"""The one exception type for errors a user can cause."""


class CvrError(Exception):
    """A problem with the user's input, config or files, told in one sentence.

    The CLI prints the message and exits with status 2, without a traceback.
    """
