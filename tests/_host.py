"""What the tests share about this host: it pauses for 20-250 ms about once a second."""

from __future__ import annotations

from dataclasses import replace

from teleop.config import Config


def ignoring_host_pauses(config: Config) -> Config:
    """`config` with stall faults only past 1 s.

    With the 20 ms default every pause of this VM is a fault that holds the slave until the
    master returns to where it was, and a drag, a script or a step target that has moved on
    never does. Tests of something else that drive the real-time engine use this; the fault
    path has its own tests (test_safety, test_engine).
    """
    safety = replace(config.teleop.safety, stall_threshold_s=1.0)
    return replace(config, teleop=replace(config.teleop, safety=safety))
