"""The process model: common memory, cyclic processes on processors, and two executors.

- :mod:`~jtservo.rcs.schema` and :mod:`~jtservo.rcs.store`: typed records and the stores
  that hold them (process-local, or shared memory under a seqlock); the transport seam.
- :mod:`~jtservo.rcs.process`: cyclic processes and their triggers.
- :mod:`~jtservo.rcs.config`: allocation of processes to processors, checked once.
- :mod:`~jtservo.rcs.lockstep` and :mod:`~jtservo.rcs.realtime`: the executors.
- :mod:`~jtservo.rcs.trace`: the timing trace and what is measured from it.
"""

from jtservo.rcs.config import ProcessorSpec, ProcessSpec, RcsConfig, parse
from jtservo.rcs.exceptions import (
    BufferUsageError,
    ConfigError,
    ProcessFailedError,
    RcsError,
    ReadTimeoutError,
    StartTimeoutError,
)
from jtservo.rcs.lockstep import LockstepExecutor
from jtservo.rcs.process import Await, CyclicProcess, Free, Io, OnNew, Period, State
from jtservo.rcs.schema import Field, RecordSchema
from jtservo.rcs.store import LocalStore, Record, SharedStore, Store
from jtservo.rcs.trace import Trace

__all__ = [
    "Await",
    "BufferUsageError",
    "ConfigError",
    "CyclicProcess",
    "Field",
    "Free",
    "Io",
    "LocalStore",
    "LockstepExecutor",
    "OnNew",
    "Period",
    "ProcessFailedError",
    "ProcessSpec",
    "ProcessorSpec",
    "RcsConfig",
    "RcsError",
    "ReadTimeoutError",
    "Record",
    "RecordSchema",
    "SharedStore",
    "StartTimeoutError",
    "State",
    "Store",
    "Trace",
    "parse",
]
