"""The toolkit's one exception type for bad input."""


class CamobsInputError(ValueError):
    """Input that violates a documented condition; the message names it."""
