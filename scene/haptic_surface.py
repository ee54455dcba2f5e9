"""Which surface the rendered contact comes from, and the scans that keep it current.

A session renders contact from pybullet's contact points ("simulation", the default), or from a
tool proxy on a surface index: the true boxes ("primitives") or the surface reconstructed from a
simulated scan ("scan"). The slave's physics always runs against the true world; only the
rendered contact changes. This module owns the index, the proxy state and the scan bookkeeping.

Rescans: `rescan="sync"` scans in the calling thread whenever the scene changes (headless runs:
deterministic); `rescan="manual"` only counts the change and leaves the scan to the owner (the
engine asks its scan worker and swaps the ready index in between ticks).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from scene.config import CONTACT_SURFACES, SceneConfig
from scene.contact import ContactRecord
from scene.errors import ScanError
from scene.reconstruction import Reconstruction
from scene.scanning import (
    scan_scene,
    surface_from_reconstruction,
    surface_from_world,
)
from scene.surface import ProxyState, SurfaceIndex, proxy_reset_cache, proxy_step
from scene.world import PhysicsWorld

RESCAN_POLICIES = ("sync", "manual")


@dataclass(frozen=True)
class SurfaceStatus:
    """What the UI and logs show about the haptic surface.

    Attributes:
        source: "scan" or "primitives".
        version: how many indices have been swapped in (the first is 1).
        scene_version: how many scene changes the session has applied.
        triangles: triangles in the current index.
        points: scan points behind it (0 for primitives).
        last_scan_s: wall time of the last scan and reconstruction (0 for primitives).
        index_build_s: wall time of the last index build (the part that runs between ticks).
    """

    source: str
    version: int
    scene_version: int
    triangles: int
    points: int
    last_scan_s: float
    index_build_s: float


class HapticSurface:
    """The proxy's surface for one session.

    Args:
        world: the session's physics world (scanned or meshed as it stands).
        scene: the scene section (`contact_surface`, scanner, reconstruction).
        tool_radius_m: the tool sphere's radius.
        rescan: "sync" or "manual" (see the module docstring).
    """

    def __init__(
        self, world: PhysicsWorld, scene: SceneConfig, tool_radius_m: float, rescan: str = "sync"
    ) -> None:
        if scene.contact_surface not in CONTACT_SURFACES or scene.contact_surface == "simulation":
            raise ValueError(
                f"scene: contact_surface={scene.contact_surface!r} has no proxy surface; use "
                "'scan' or 'primitives'"
            )
        if rescan not in RESCAN_POLICIES:
            raise ValueError(f"haptic surface: rescan={rescan!r}; use one of {RESCAN_POLICIES}")
        self.world, self.scene, self.radius_m, self.rescan = world, scene, tool_radius_m, rescan
        self.source = scene.contact_surface
        self.proxy = ProxyState()
        self.version = 0
        self.scene_version = 0
        self.scans = 0
        self.reconstruction: Reconstruction | None = None
        self.index: SurfaceIndex | None = None
        self.last_scan_s = 0.0
        self.index_build_s = 0.0
        self.scan_errors = 0
        self.last_error = ""
        self._rebuild()  # the first surface: a failure here is the session's failure

    def _rebuild(self) -> None:
        """Meshes or scans the world now (the first surface, and every sync rescan)."""
        if self.source == "primitives":
            t0 = time.perf_counter()
            self.swap(surface_from_world(self.world), None)
            self.index_build_s = time.perf_counter() - t0
            return
        t0 = time.perf_counter()
        _, rec = scan_scene(self.world, self.scene, self.scans)
        self.last_scan_s = time.perf_counter() - t0
        self.scans += 1
        self.swap_reconstruction(rec)

    def swap_reconstruction(self, rec: Reconstruction) -> None:
        """Indexes a reconstruction and swaps it in (between ticks: it holds the GIL ~3 ms)."""
        t0 = time.perf_counter()
        index = surface_from_reconstruction(rec)
        self.index_build_s = time.perf_counter() - t0
        self.swap(index, rec)

    def swap(self, index: SurfaceIndex, rec: Reconstruction | None) -> None:
        """Makes `index` the surface from the next tick on."""
        self.index, self.reconstruction = index, rec
        self.proxy = proxy_reset_cache(self.proxy)
        self.version += 1

    def scene_changed(self) -> None:
        """The world changed (an obstacle, a material): re-mesh, rescan, or count it."""
        self.scene_version += 1
        if self.source == "primitives" or self.rescan == "sync":
            try:
                self._rebuild()
            except ScanError as err:  # keep the surface it has; say why the new one failed
                self.scan_failed(str(err))

    def scan_failed(self, message: str) -> None:
        """Counts a scan that gave no surface; the current one stays."""
        self.scan_errors += 1
        self.last_error = message

    def contact(self, sensed: ContactRecord, goal_m: npt.NDArray[np.float64]) -> ContactRecord:
        """The rendered contact: the proxy's geometry with the simulation's sensed forces.

        Args:
            sensed: pybullet's contact record (the slave's own force sensing).
            goal_m: (3,) the tool sphere's centre.
        """
        assert self.index is not None
        self.proxy, record = proxy_step(
            self.index, self.proxy, goal_m, self.radius_m, self.scene.proxy_skin_m
        )
        if not record.in_contact:
            return record
        return replace(
            record,
            n_points=sensed.n_points,
            normal_force_n=sensed.normal_force_n,
            friction_force_world_n=sensed.friction_force_world_n,
        )

    def status(self) -> SurfaceStatus:
        """The surface as the UI shows it."""
        rec = self.reconstruction
        return SurfaceStatus(
            self.source,
            self.version,
            self.scene_version,
            0 if self.index is None else self.index.n_triangles,
            0 if rec is None else int(rec.cloud_m.shape[0]),
            self.last_scan_s,
            self.index_build_s,
        )
