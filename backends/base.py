"""The backend protocol: a backend turns a :class:`~backends.scene.Scene` into a
:class:`~backends.result.RunResult`."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from .result import RunResult
from .scene import Scene


@runtime_checkable
class Backend(Protocol):
    """What every DEM backend provides.

    Attributes
    ----------
    name : str
        Short name used on the command line (``numba``, ``liggghts``, ``mock``).
    """

    name: str

    def version(self) -> str:
        """Version string of the engine (part of a run's identity in a store)."""
        ...

    def available(self) -> bool:
        """Whether the backend can run here (for example, its program is installed)."""
        ...

    def run(self, scene: Scene, *, progress: bool | None = None) -> RunResult:
        """Run the scene and return what it asked to record.

        ``progress=None`` shows a progress bar only when stderr is a terminal and the run
        is expected to take more than a few seconds.
        Raises :class:`straw_errors.SimulationDiverged` when the run becomes unphysical and
        :class:`straw_errors.BackendError` subclasses for other failures.
        """
        ...
