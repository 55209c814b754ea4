"""The one exception type that means "the user asked for something we cannot do".

The CLI prints a UserError as a one-line message and exits non-zero; anything else is a bug
and keeps its traceback.
"""


class UserError(Exception):
    """Bad input or an impossible request, explained in words a user can act on."""
