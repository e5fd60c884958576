"""The three contact tasks of the paper (R28), by name."""

from forcerft_drake.errors import ForceRFTError
from forcerft_drake.tasks.base import InitialState, Task
from forcerft_drake.tasks.plug_insertion import PlugInsertion
from forcerft_drake.tasks.ring_on_peg import RingOnPeg
from forcerft_drake.tasks.wiping import Wiping

TASKS: dict[str, type[Task]] = {
    PlugInsertion.name: PlugInsertion,
    RingOnPeg.name: RingOnPeg,
    Wiping.name: Wiping,
}
CONTROLLERS = ("expert", "nominal", "idle")


def make_task(name: str) -> Task:
    try:
        return TASKS[name]()
    except KeyError:
        raise ForceRFTError(
            f"unknown task {name!r} (choose from {', '.join(sorted(TASKS))})") from None


__all__ = ["CONTROLLERS", "TASKS", "InitialState", "Task", "make_task"]
