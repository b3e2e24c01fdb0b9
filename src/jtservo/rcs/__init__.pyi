"""Type stub of the package's public names: its imports are made lazily at run time
(lazy_loader reads this file), so importing the package loads only what is used."""

from .config import ProcessorSpec, ProcessSpec, RcsConfig, parse
from .exceptions import (
    BufferUsageError,
    ConfigError,
    ProcessFailedError,
    RcsError,
    ReadTimeoutError,
    StartTimeoutError,
)
from .lockstep import LockstepExecutor
from .network import Endpoints, Liveliness, ZenohStore, ZenohTransport
from .process import Await, CyclicProcess, Free, Io, OnNew, Period, State
from .schema import Field, RecordSchema
from .store import LocalStore, Record, SharedStore, Store
from .trace import Trace

__all__ = [
    "Await",
    "BufferUsageError",
    "ConfigError",
    "CyclicProcess",
    "Endpoints",
    "Field",
    "Free",
    "Io",
    "Liveliness",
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
    "ZenohStore",
    "ZenohTransport",
    "parse",
]
