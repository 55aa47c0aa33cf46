"""The one way the checker says no."""


class CheckFailure(Exception):
    """The claim does not follow: ``step`` names where the argument broke."""

    def __init__(self, step: str, message: str):
        super().__init__(f"{step}: {message}")
        self.step = step
        self.message = message
