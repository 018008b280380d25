"""One error hierarchy for the whole project.

Every message is a single line that says what is wrong and what to change; the CLI prints it
without a traceback and maps the class to an exit status (ConfigError/TrackError -> 2,
InfeasibleError/SolveError/RunError -> 3).
"""


class LapPlannerError(Exception):
    """Base class of every error lap_planner raises on purpose."""

    exit_code = 1


class ConfigError(LapPlannerError, ValueError):
    """A configuration file or a command-line value is invalid (also a ValueError, as a bad
    value is to the rest of Python)."""

    exit_code = 2


class TrackError(LapPlannerError):
    """A track file cannot be read or describes no usable closed track."""

    exit_code = 2


class InfeasibleError(LapPlannerError):
    """The scenario has no solution (for example: the energy budget cannot complete a lap)."""

    exit_code = 3


class SolveError(LapPlannerError):
    """The solver failed or stopped without a usable solution."""

    exit_code = 3


class RunError(LapPlannerError):
    """A closed-loop run failed: a node process stopped early or without its results."""

    exit_code = 3


def one_line(exc: BaseException, limit: int = 1000) -> str:
    """An error as the one line a command or node prints: whitespace folded, length capped."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= limit else text[:limit - 3] + "..."


def quiet_numerics() -> None:
    """Keep numpy's floating-point warnings off stderr (a command prints one line; results
    are checked for finiteness where it matters, not warned about)."""
    import warnings

    import numpy as np
    warnings.simplefilter("ignore", RuntimeWarning)
    np.seterr(all="ignore")
