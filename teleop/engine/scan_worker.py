"""The scan worker: a process that scans and reconstructs a replica of the engine's world.

Rendering a scan (~0.3 s) and meshing it (~0.3-0.7 s) hold the GIL for their whole length, so
they cannot share a process with the 1 kHz engine. The worker keeps its own pybullet world,
brings it to the state a request describes (objects, materials, robot pose: the arm occludes the
scan as it would a real scanner), scans it and writes the reconstruction to a file (`.npz`) in
the session's scan folder. Only the path travels over the pipes: a 0.5 MB message would block
the engine's send until the reader drained it, and a tick must never wait on another process.
The engine process talks to it over its own pipe; the UI process starts and stops it.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import traceback
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # open3d (0.6 s to import) loads only where a surface is indexed
    from scene.reconstruction import Reconstruction


_ARRAYS = ("vertices_m", "triangles", "triangle_labels", "cloud_m", "cloud_labels", "scanner_m")


def save_reconstruction(rec: Reconstruction, path: Path) -> dict[str, Any]:
    """Writes the reconstruction's arrays to `path` (.npz); returns the message that names it."""
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **{name: getattr(rec, name) for name in _ARRAYS})
    os.replace(tmp, path)  # a reader never sees a half-written file
    return {
        "path": str(path),
        "label_names": list(rec.label_names),
        "timings_s": dict(rec.timings_s),
        "method": rec.method,
        "points": int(rec.cloud_m.shape[0]),
        "triangles": int(rec.triangles.shape[0]),
    }


def load_reconstruction(message: dict[str, Any]) -> Reconstruction:
    """The reconstruction a `save_reconstruction` message names.

    Raises:
        OSError, ValueError, KeyError: the file is missing or not a reconstruction.
    """
    from scene.reconstruction import Reconstruction

    with np.load(message["path"]) as data:
        arrays = {name: data[name] for name in _ARRAYS}
    return Reconstruction(
        arrays["vertices_m"].astype(float),
        arrays["triangles"].astype(np.int32),
        arrays["triangle_labels"].astype(np.int32),
        tuple(message["label_names"]),
        arrays["cloud_m"].astype(float),
        arrays["cloud_labels"].astype(np.int32),
        arrays["scanner_m"].astype(float),
        dict(message["timings_s"]),
        str(message["method"]),
    )


def load_cloud(path: str) -> tuple[np.ndarray, np.ndarray]:
    """(points (N, 3) float32, labels (N,)) of a saved reconstruction, for the page."""
    with np.load(path) as data:
        return data["cloud_m"].astype(np.float32), data["cloud_labels"]


def scan_request(session: Any, request_id: int, config_data: dict[str, Any]) -> dict[str, Any]:
    """What the worker needs to reproduce `session`'s world: objects, materials, robot pose."""
    world = session.world
    q, _ = world.joint_state()
    return {
        "id": request_id,
        "config": config_data,
        "objects": [
            (o.name, list(o.center_m), list(o.half_extents_m), o.material.name)
            for o in world.objects.values()
        ],
        "q_rad": q.tolist(),
    }


def stop_process(process: Any, engine_end: Any, timeout_s: float) -> None:
    """Waits up to a second for a worker to exit by itself, terminates it if it has not, and
    closes the pipe end it would have handed to the engine (shared by the scan and MPC workers)."""
    if process.is_alive():
        process.join(min(timeout_s, 1.0))
        if process.is_alive():
            process.terminate()
            process.join(timeout_s)
    with contextlib.suppress(OSError):
        engine_end.close()


def _release_freed_memory() -> None:
    """Hands the freed heap back to the OS after a scan (glibc's malloc_trim).

    A scan allocates and frees ~100 MB of arrays; glibc keeps the freed pages, so the worker's
    RSS wandered 475-520 MB over a dozen scans. Trimmed, it stays within 0.3 MB.
    """
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc: nothing to trim
        pass


def _worker_main(conn: Any, folder: str) -> None:
    """Serves scan requests until told to stop or the engine's end of the pipe closes."""
    # Imported here: the parent process need not load open3d to start the worker.
    from scene.errors import ScanError
    from scene.materials import get_material
    from scene.robots import load_robot
    from scene.scanning import scan_scene
    from scene.world import PhysicsWorld
    from teleop.config_io import config_from_dict

    world: PhysicsWorld | None = None
    built_from: tuple[str, str] | None = None
    scans = 0
    try:
        while True:
            try:
                kind, payload = conn.recv()
            except (EOFError, OSError):
                return
            if kind == "stop":
                return
            request_id = payload.get("id", -1) if isinstance(payload, dict) else -1
            try:
                config = config_from_dict(payload["config"])
                key = (repr(config.robot), repr(asdict(config.scene)))
                if world is None or key != built_from:
                    if world is not None:
                        world.close()
                    world = PhysicsWorld(load_robot(config.robot), config.scene)
                    built_from = key
                wanted = {name: rest for name, *rest in payload["objects"]}
                for name in [n for n in world.objects if n not in wanted]:
                    world.remove_box(name)  # from a session that has since been reset
                for name, (center, half, material) in wanted.items():
                    mat = get_material(material, config.scene.material_set)
                    current = world.objects.get(name)
                    if current is not None and tuple(current.half_extents_m) != tuple(half):
                        world.remove_box(name)
                        current = None
                    if current is None:
                        world.add_box(name, tuple(center), tuple(half), mat)
                        continue
                    if current.material.name != mat.name:
                        world.set_material(name, mat)
                    if tuple(world.objects[name].center_m) != tuple(center):
                        world.move_box(name, center)
                world.reset(payload["q_rad"])
                _, rec = scan_scene(world, config.scene, scans)
                scans += 1
                path = Path(folder) / f"scan_{request_id}.npz"
                reply = ("surface", {"id": request_id, **save_reconstruction(rec, path)})
                # The engine has read the one before the last by now; keep the folder small.
                with contextlib.suppress(OSError):
                    (Path(folder) / f"scan_{request_id - 2}.npz").unlink()
            except (ScanError, ValueError, KeyError, TypeError) as err:
                reply = ("scan_failed", {"id": request_id, "error": str(err)})
            except Exception:  # anything else: report it, keep serving
                reply = ("scan_failed", {"id": request_id, "error": traceback.format_exc()})
            try:
                conn.send(reply)
            except OSError:  # the engine is gone
                return
            _release_freed_memory()
    finally:
        if world is not None:
            world.close()


class ScanWorker:
    """Starts the worker process; `engine_end` is the pipe end to hand to the engine process.

    Args:
        folder: where the worker writes its reconstructions.
    """

    def __init__(self, folder: str) -> None:
        ctx = mp.get_context("spawn")
        self.engine_end, worker_end = ctx.Pipe()
        self.process = ctx.Process(
            target=_worker_main, args=(worker_end, folder), name="telehaptics-scan", daemon=True
        )
        self.process.start()
        worker_end.close()

    def release_engine_end(self) -> None:
        """Closes this process's copy of the engine's end once the engine holds it."""
        self.engine_end.close()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stops the worker (idempotent). It exits by itself once the engine's end has closed;
        one busy with a scan (nothing to save) is terminated after a short wait."""
        stop_process(self.process, self.engine_end, timeout_s)
