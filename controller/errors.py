"""The controller package's exceptions. Bad arguments are plain `ValueError`."""


class ControllerError(Exception):
    """Base of every error the controller package raises on purpose."""


class ConvergenceError(ControllerError):
    """A solver stopped without meeting its tolerance; the shape it had is not trusted."""

    def __init__(self, message: str, iterations: int, residual: float) -> None:
        super().__init__(f"{message} (after {iterations} iterations, residual {residual:.3g})")
        self.iterations = iterations
        self.residual = residual
