"""The one exception type for errors a user can cause."""


class CvrError(Exception):
    """A problem with the user's input, config or files, told in one sentence.

    The CLI prints the message and exits with status 2, without a traceback.
    """


class StoreError(CvrError, ValueError):
    """A store (or a file of one) that cvr cannot read as it is: damaged, altered, of another
    format or version. A ValueError too, as a library's caller (xarray's) expects of bad data."""


class StoreNotFoundError(StoreError, FileNotFoundError):
    """No store at the path given: a FileNotFoundError too, as ``open`` raises."""
