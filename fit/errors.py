"""The error every part of a fit raises for a request it cannot carry out."""


class FitError(ValueError):
    """A fit was asked for something impossible (unknown group, bad bound, bad start)."""
