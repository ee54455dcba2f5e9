"""Derives the project's Panda URDF from example-robot-data's copy.

example-robot-data carries the identified inertials of Gaz et al. 2019 (pybullet_data's copy has
placeholder inertias). The derivation keeps links 0-8 with their inertials, limits and meshes,
drops the gripper (hand and fingers), adds the steel sphere tool at the flange (`panda_link8`),
and rewrites `package://` mesh paths to absolute paths so that pybullet and pinocchio load the
same file. The result is cached under a content hash, so concurrent processes never race.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import os
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

from scene._urdf_tx60l import tool_sphere_xml
from scene.errors import RobotFileError

_DIST = "example-robot-data"
_PACKAGE_PREFIX = "package://example-robot-data/"
_DROPPED_LINKS = frozenset(
    {"panda_hand", "panda_hand_tcp", "panda_leftfinger", "panda_rightfinger"}
)


def example_robot_data_root() -> Path:
    """Returns example-robot-data's share folder, or raises naming the missing package."""
    try:
        dist = importlib.metadata.distribution(_DIST)
    except importlib.metadata.PackageNotFoundError as err:
        raise RobotFileError(
            f"the Panda needs the '{_DIST}' package (pip install {_DIST}); it is not installed"
        ) from err
    root = Path(str(dist.locate_file("cmeel.prefix/share/example-robot-data")))
    if not root.is_dir():
        raise RobotFileError(f"'{_DIST}' is installed but its data folder {root} is missing")
    return root


def panda_urdf_text(source_urdf: Path, data_root: Path) -> str:
    """Returns the derived URDF text for `source_urdf` (example-robot-data's panda.urdf)."""
    try:
        tree = ET.parse(source_urdf)
    except FileNotFoundError as err:
        raise RobotFileError(f"Panda URDF not found: {source_urdf}") from err
    except ET.ParseError as err:
        raise RobotFileError(f"Panda URDF {source_urdf} is not valid XML: {err}") from err
    robot = tree.getroot()
    for link in list(robot.findall("link")):
        if link.get("name") in _DROPPED_LINKS:
            robot.remove(link)
    for joint in list(robot.findall("joint")):
        child = joint.find("child")
        if child is not None and child.get("link") in _DROPPED_LINKS:
            robot.remove(joint)
    for mesh in robot.iter("mesh"):
        filename = mesh.get("filename", "")
        if filename.startswith(_PACKAGE_PREFIX):
            mesh.set("filename", str(data_root / filename[len(_PACKAGE_PREFIX) :]))
    robot.extend(ET.fromstring(f"<tool>{tool_sphere_xml('panda_link8')}</tool>"))
    ET.indent(tree)
    header = (
        "<?xml version='1.0'?>\n"
        f"<!-- Derived by scene/_urdf_panda.py from {source_urdf}: gripper removed, steel sphere "
        "tool at panda_link8. Do not edit. -->\n"
    )
    return header + ET.tostring(robot, encoding="unicode") + "\n"


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    path = Path(base) / "telehaptics" / "urdf"
    try:
        path.mkdir(parents=True, exist_ok=True)
        return path
    except OSError:
        # A read-only home still gets a working robot: fall back to the temp folder.
        path = Path(tempfile.gettempdir()) / "telehaptics-urdf"
        path.mkdir(parents=True, exist_ok=True)
        return path


def panda_urdf_path() -> Path:
    """Writes (once) and returns the path of the derived Panda URDF."""
    root = example_robot_data_root()
    text = panda_urdf_text(root / "robots/panda_description/urdf/panda.urdf", root)
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    path = _cache_dir() / f"panda_sphere_tool_{digest}.urdf"
    if not path.exists():
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".urdf.tmp")
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    return path
