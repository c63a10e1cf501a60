"""The toolkit's one exception type for bad input."""


class CamobsInputError(ValueError):
    """Input that violates a documented condition; the message names it."""


def did_you_mean(word, options) -> str:
    """`` (did you mean 'fx'?)`` for the closest of ``options`` to a misspelt ``word``
    (difflib's ratio >= 0.6), else ``""``: appended to an unknown-name message."""
    import difflib

    if not isinstance(word, str):
        return ""
    close = difflib.get_close_matches(word, [str(o) for o in options], n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""
