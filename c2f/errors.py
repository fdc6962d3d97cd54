"""The one exception type for errors a user can cause.

Bad files, bad rows, bad options: anything the user can fix raises :class:`C2FError` with a
message that names the file, the row or line, the field, and what is wrong. ``python -m c2f``
prints that message on one line and exits with code 2, without a traceback. Programming errors
stay ordinary Python exceptions.
"""


class C2FError(Exception):
    """A user-caused error; the message says where (file, row, field) and what is wrong."""


def at(path, what, line=None, field=None):
    """Build an error naming ``path`` (and ``line`` / ``field`` when known) and ``what`` is wrong."""
    where = str(path)
    if line is not None:
        where += f", line {line}"
    if field is not None:
        where += f", field '{field}'"
    return C2FError(f"{where}: {what}")
