"""The haptic engine: `Session.step` at 1 kHz in its own process, and its UI-side client.

- `schema`: the snapshot (`EngineSnapshot`), defined once; its shared layout and codec.
- `seqlock`: the one-writer shared array the snapshot travels in.
- `commands`: the typed commands and replies on the pipe.
- `loop`: the engine's loop (`EngineLoop`), which takes its clock.
- `client`: `Engine`, the UI side. `scan_worker`: scans and reconstructions off the engine.
"""

from teleop.engine.client import Engine, EngineError
from teleop.engine.commands import (
    Command,
    MasterTarget,
    Record,
    Reset,
    Scan,
    SendEvent,
    Set,
    Stop,
    SwitchRobot,
    Target,
)
from teleop.engine.loop import EngineConfig
from teleop.engine.schema import EngineSnapshot

__all__ = [
    "Command",
    "Engine",
    "EngineConfig",
    "EngineError",
    "EngineSnapshot",
    "MasterTarget",
    "Record",
    "Reset",
    "Scan",
    "SendEvent",
    "Set",
    "Stop",
    "SwitchRobot",
    "Target",
]
