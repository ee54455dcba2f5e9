"""Writes the Staubli TX60L URDF from the facts in the project's robot notes.

Kinematics follow the ROS-Industrial tx60l description (joint origins, axes), limits follow the
Staubli TX series 60 manual, link masses and centres of mass the CAD-derived description. The
geometry is primitive (one cylinder or box per link) and each link's inertia tensor is that of the
solid primitive with the link's listed mass, placed at the listed centre of mass. Frame-only links
(`flange`) carry an explicit zero inertial so pybullet does not give them its default 1 kg.

Run `.venv/bin/python scripts/gen_tx60l_urdf.py` to rewrite `scene/assets/tx60l.urdf`; a test
checks that the committed file is exactly this module's output.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

TOOL_RADIUS_M = 0.025
STEEL_DENSITY_KG_PER_M3 = 7850.0
URDF_PATH = Path(__file__).parent / "assets" / "tx60l.urdf"


@dataclass(frozen=True)
class _Cylinder:
    radius_m: float
    length_m: float
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def inertia_diag(self, mass_kg: float) -> tuple[float, float, float]:
        """Solid cylinder about its own centre, axis along its local z."""
        r, h = self.radius_m, self.length_m
        i_side = mass_kg * (3.0 * r * r + h * h) / 12.0
        return (i_side, i_side, 0.5 * mass_kg * r * r)

    def geometry_xml(self) -> str:
        return f'<cylinder radius="{self.radius_m:g}" length="{self.length_m:g}"/>'


@dataclass(frozen=True)
class _Box:
    size_m: tuple[float, float, float]
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def inertia_diag(self, mass_kg: float) -> tuple[float, float, float]:
        """Solid box about its own centre."""
        a, b, c = self.size_m
        return (
            mass_kg * (b * b + c * c) / 12.0,
            mass_kg * (a * a + c * c) / 12.0,
            mass_kg * (a * a + b * b) / 12.0,
        )

    def geometry_xml(self) -> str:
        a, b, c = self.size_m
        return f'<box size="{a:g} {b:g} {c:g}"/>'


@dataclass(frozen=True)
class _Link:
    name: str
    mass_kg: float
    com_m: tuple[float, float, float]
    shape: _Cylinder | _Box
    # The inertia is the primitive's, expressed in the primitive's own axes (rpy of the shape).
    rgba: str = "0.95 0.65 0.15 1"


@dataclass(frozen=True)
class _Joint:
    name: str
    parent: str
    child: str
    xyz: tuple[float, float, float]
    axis: tuple[float, float, float]
    lower_deg: float
    upper_deg: float
    velocity_deg_s: float
    effort_nm: float


_GREY = "0.3 0.3 0.32 1"
_LINKS = (
    _Link("base_link", 4.660, (0.0, 0.0, 0.15), _Cylinder(0.10, 0.30, (0.0, 0.0, 0.15)), _GREY),
    _Link("link_1", 6.991, (0.0, 0.025, -0.053), _Cylinder(0.085, 0.15, (0.0, 0.0, -0.03))),
    _Link("link_2", 5.214, (0.0, 0.171, 0.175), _Box((0.09, 0.08, 0.52), (0.0, 0.01, 0.2))),
    _Link(
        "link_3",
        4.528,
        (0.004, 0.026, -0.007),
        _Cylinder(0.06, 0.14, (0.0, 0.02, 0.0), (math.pi / 2.0, 0.0, 0.0)),
    ),
    _Link("link_4", 3.481, (-0.001, 0.0, 0.288), _Cylinder(0.045, 0.36, (0.0, 0.0, 0.22))),
    _Link("link_5", 0.163, (0.0, 0.0, 0.013), _Cylinder(0.03, 0.06, (0.0, 0.0, 0.03)), _GREY),
    _Link("link_6", 0.0082, (0.0, 0.0, -0.005), _Cylinder(0.03, 0.01, (0.0, 0.0, -0.005)), _GREY),
)
_JOINTS = (
    _Joint("joint_1", "base_link", "link_1", (0, 0, 0.375), (0, 0, 1), -180, 180, 435, 126),
    _Joint("joint_2", "link_1", "link_2", (0, 0, 0), (0, 1, 0), -127.5, 127.5, 385, 47),
    _Joint("joint_3", "link_2", "link_3", (0, 0.02, 0.40), (0, 1, 0), -152.5, 152.5, 500, 32),
    _Joint("joint_4", "link_3", "link_4", (0, 0, 0), (0, 0, 1), -270, 270, 995, 7),
    _Joint("joint_5", "link_4", "link_5", (0, 0, 0.45), (0, 1, 0), -122.5, 132.5, 1065, 8),
    _Joint("joint_6", "link_5", "link_6", (0, 0, 0.07), (0, 0, 1), -270, 270, 1445, 2),
)


def _vec(v: tuple[float, ...]) -> str:
    return " ".join(f"{x:.10g}" for x in v)


def _link_xml(link: _Link) -> str:
    shape = link.shape
    ixx, iyy, izz = shape.inertia_diag(link.mass_kg)
    return f"""  <link name="{link.name}">
    <inertial>
      <origin xyz="{_vec(link.com_m)}" rpy="{_vec(shape.rpy)}"/>
      <mass value="{link.mass_kg:g}"/>
      <inertia ixx="{ixx:.8g}" ixy="0" ixz="0" iyy="{iyy:.8g}" iyz="0" izz="{izz:.8g}"/>
    </inertial>
    <visual>
      <origin xyz="{_vec(shape.xyz)}" rpy="{_vec(shape.rpy)}"/>
      <geometry>{shape.geometry_xml()}</geometry>
      <material name="{link.name}_colour"><color rgba="{link.rgba}"/></material>
    </visual>
    <collision>
      <origin xyz="{_vec(shape.xyz)}" rpy="{_vec(shape.rpy)}"/>
      <geometry>{shape.geometry_xml()}</geometry>
    </collision>
  </link>
"""


def _joint_xml(j: _Joint) -> str:
    return f"""  <joint name="{j.name}" type="revolute">
    <parent link="{j.parent}"/>
    <child link="{j.child}"/>
    <origin xyz="{_vec(j.xyz)}" rpy="0 0 0"/>
    <axis xyz="{_vec(j.axis)}"/>
    <limit lower="{math.radians(j.lower_deg):.10g}" upper="{math.radians(j.upper_deg):.10g}"
           velocity="{math.radians(j.velocity_deg_s):.10g}" effort="{j.effort_nm:g}"/>
  </joint>
"""


def tool_sphere_xml(parent_link: str, radius_m: float = TOOL_RADIUS_M) -> str:
    """The steel sphere tool tip (seed 002: r = 0.025 m), its centre one radius past the flange.

    Its link frame is the sphere's centre and carries the inertial at its origin, so pybullet's
    centre-of-mass frame and the URDF link frame coincide for this link.
    """
    mass_kg = STEEL_DENSITY_KG_PER_M3 * 4.0 / 3.0 * math.pi * radius_m**3
    i = 0.4 * mass_kg * radius_m**2
    return f"""  <joint name="tool_joint" type="fixed">
    <parent link="{parent_link}"/>
    <child link="tool_sphere"/>
    <origin xyz="0 0 {radius_m:g}" rpy="0 0 0"/>
  </joint>
  <link name="tool_sphere">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="{mass_kg:.8g}"/>
      <inertia ixx="{i:.8g}" ixy="0" ixz="0" iyy="{i:.8g}" iyz="0" izz="{i:.8g}"/>
    </inertial>
    <visual>
      <geometry><sphere radius="{radius_m:g}"/></geometry>
      <material name="steel"><color rgba="0.75 0.76 0.78 1"/></material>
    </visual>
    <collision>
      <geometry><sphere radius="{radius_m:g}"/></geometry>
    </collision>
  </link>
"""


def tx60l_urdf_text() -> str:
    """Returns the full TX60L URDF (arm, frame-only flange, steel sphere tool)."""
    parts = [
        '<?xml version="1.0"?>\n',
        "<!-- Generated by scene/_urdf_tx60l.py; edit that file, not this one. -->\n",
        '<robot name="staubli_tx60l">\n',
    ]
    for link, joint in zip(_LINKS[:-1], _JOINTS, strict=True):
        parts += [_link_xml(link), _joint_xml(joint)]
    parts.append(_link_xml(_LINKS[-1]))
    parts.append(
        """  <joint name="flange_joint" type="fixed">
    <parent link="link_6"/>
    <child link="flange"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="flange">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
"""
    )
    parts.append(tool_sphere_xml("flange"))
    parts.append("</robot>\n")
    return "".join(parts)


def write_tx60l_urdf(path: Path = URDF_PATH) -> Path:
    """Writes the generated URDF to `path` and returns it."""
    path.write_text(tx60l_urdf_text())
    return path
