"""The one exception type the CLI turns into a one-line error."""


class QlabError(Exception):
    """A problem the user can fix (bad input, missing file, unknown name).

    The CLI prints ``qlab: error: <message>`` on stderr and exits non-zero; the message
    should say what was wrong and what would be valid.
    """
