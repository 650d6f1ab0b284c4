"""Errors raised by the evaluation contract."""


class EvaluationInputError(ValueError):
    """A trace handed to the evaluation contract is unusable (shape, dtype, range or settings)."""
