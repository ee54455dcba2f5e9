"""The master side: input sources, the virtual device and the operator's hand, filters, mapping."""

from __future__ import annotations

from teleop.master.device import (
    DeviceState,
    MasterConfig,
    MasterState,
    apply_feedback,
    device_step,
    read_master,
)
from teleop.master.filters import MOTION_FILTERS, FilterConfig, motion_filter
from teleop.master.mapping import FixedMapping, MappingConfig, MappingState, map_step, mapping_init
from teleop.master.sources import (
    JitterConfig,
    Jittered,
    MasterSource,
    SampleStream,
    WaypointPath,
    press_slide_path,
)

__all__ = [
    "MOTION_FILTERS",
    "DeviceState",
    "FilterConfig",
    "FixedMapping",
    "JitterConfig",
    "Jittered",
    "MappingConfig",
    "MappingState",
    "MasterConfig",
    "MasterSource",
    "MasterState",
    "SampleStream",
    "WaypointPath",
    "apply_feedback",
    "device_step",
    "map_step",
    "mapping_init",
    "motion_filter",
    "press_slide_path",
    "read_master",
]
