"""Exceptions for bad user input. The CLI turns these into one-line errors (exit status 2)."""


class UserInputError(ValueError):
    """Base class of every error caused by bad input rather than by a bug."""
