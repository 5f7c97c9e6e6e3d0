"""Every exception ilc-pin raises.

All derive from :class:`IlcPinError`; the subclasses are there for callers
who catch them apart:

* :class:`ModelError`: the arm (a URDF, a robot name, a frame, a joint, a
  task, inertial parameters);
* :class:`UnstableGains`: impedance or controller gains that cannot work;
* :class:`ConfigError`: a scenario or sweep file, or a command-line value;
* :class:`ResultsError`: a results folder that is not this run's;
* :class:`BuildError`: the C compiler or the cache of generated code;
* :class:`ViewerError`: the Meshcat viewer;
* :class:`InputError`: a value passed to the library of the wrong shape,
  not finite, or out of range (also a :class:`ValueError`);
* :class:`StorageError`: a file that could not be written or read (disk
  full, read-only, permissions), saying what was kept;
* :class:`WorkerError`: a worker process or a Dask cluster that failed;
* :class:`HardwareFault`: a robot that refused a command and stopped (a
  torque rate or an effort beyond its limits, a plant that died).

Every message says what was wrong, what would have been valid, and how to fix
it, on one line.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class IlcPinError(Exception):
    """Root of every exception raised by ilc-pin."""


class ModelError(IlcPinError):
    """An arm model that cannot be loaded or does not fit the request."""


class URDFError(ModelError):
    """A URDF file is missing, malformed, or describes something we cannot load.

    Attributes:
        path: The URDF file (or ``"<string>"``).
        line: Line of the problem in the file, when the parser reported one.
        reason: What went wrong.
    """

    def __init__(self, path: str, reason: str, line: int | None = None):
        self.path = str(path)
        self.line = line
        self.reason = reason
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {reason}")


class RobotNotFound(ModelError):
    """An ``example-robot-data`` robot name that matches no shipped URDF."""

    def __init__(self, name: str, available: Iterable[str]):
        self.name = name
        self.available = sorted(available)
        close = difflib.get_close_matches(name, self.available, n=3)
        hint = f"did you mean {' or '.join(repr(c) for c in close)}? " if close else ""
        super().__init__(
            f"no shipped or example-robot-data robot named {name!r}; {hint}"
            f"available: {', '.join(self.available)}. "
            "Pass a URDF path (Arm.from_urdf) for any other arm."
        )


class FrameNotFound(ModelError):
    """A frame name that the model does not have."""

    def __init__(self, name: str, available: Iterable[str]):
        self.name = name
        self.available = list(available)
        super().__init__(
            f"frame {name!r} not found in the model; valid frames: {', '.join(self.available)}"
        )


class JointNotFound(ModelError):
    """A joint name that the model does not have."""

    def __init__(self, name: str, available: Iterable[str]):
        self.name = name
        self.available = list(available)
        super().__init__(
            f"joint {name!r} not found in the model; valid joints: {', '.join(self.available)}"
        )


class UnsupportedJoint(ModelError):
    """A joint on the kinematic chain that ilc-pin cannot model."""

    def __init__(self, name: str, kind: str):
        self.name = name
        self.kind = kind
        super().__init__(
            f"joint {name!r} on the chain to the end effector is a {kind}; ilc-pin supports "
            "revolute, continuous and prismatic joints (any axis). Lock it with "
            f"lock=[{name!r}] or change its type in the URDF."
        )


class TaskError(ModelError):
    """A task space that does not fit the arm (unknown name, too many dimensions)."""


class ParameterError(ModelError):
    """Inertial parameters of the wrong shape or not physically consistent."""


class UnstableGains(IlcPinError):
    """Gains that cannot work: no real positive factorisation, or unstable when sampled."""


class ConfigError(IlcPinError):
    """A scenario or sweep file, or a command-line value, that is missing, malformed or wrong."""


class ResultsError(IlcPinError):
    """A results folder that does not hold this run: another run, another format, in use."""


class BuildError(IlcPinError):
    """Generated code could not be compiled, loaded or cached."""


class ViewerError(IlcPinError):
    """The viewer could not be built or written."""


class InputError(IlcPinError, ValueError):
    """A value passed to the library of the wrong shape, not finite, or out of range."""


class StorageError(IlcPinError):
    """A file or folder that could not be written or read: disk full, read-only, permissions."""


class WorkerError(IlcPinError):
    """A worker process died, or a Dask scheduler could not be reached or used."""


class HardwareFault(IlcPinError):
    """A robot that stopped in a fault: a command beyond its limits, or its own failure.

    Raised by the write that caused it and by every call after it, with the
    same one-line reason (what, on which joint, the limit, the robot's time).
    """
