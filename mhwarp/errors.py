"""Exceptions that name what is wrong and how to fix it."""


class SceneError(ValueError):
    """A scene field is missing, of the wrong type or unit, or physically impossible."""

    def __init__(self, field: str, problem: str, fix: str):
        self.field = field
        if len(problem) > 400:  # a message names the value, it does not echo megabytes of it
            problem = problem[:400] + f"... ({len(problem)} characters)"
        self.problem, self.fix = problem, fix
        super().__init__(f"scene field '{field}': {problem}. Fix: {fix}")


class StabilityError(ValueError):
    """The time step is above the stability limit of the scene."""


class NonFiniteStateError(FloatingPointError):
    """The state became non-finite (NaN or infinity) during a run."""

    def __init__(self, step: int, disk: int, time: float, what: str = "state", stopped: int | None = None):
        self.step = step
        self.disk = disk
        self.time = time
        self.what = what
        self.stopped = step if stopped is None else stopped
        where = ("its position or velocity" if what == "state" else
                 "its force (a contact or bond of it; its own state was finite)")
        super().__init__(
            f"non-finite state at step {step} (t = {time:.6g} s), first at disk {disk}, {where}; the run "
            f"stopped at step {self.stopped}, the end of the run of steps that holds it. Usual causes: dt "
            f"too close to the critical step, initial overlaps far larger than the radii, or non-finite "
            f"input. Outputs written before step {step} are intact.")


class StageError(RuntimeError):
    """A loading stage could not reach its goal (e.g. consolidation short of balance); the
    message says what was reached and which setting to change."""
