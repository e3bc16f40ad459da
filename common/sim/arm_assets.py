"""URDF text for the slave arm: PyBullet's KUKA LBR iiwa 14 with a rigid tool on a fixed joint.

The iiwa model (``pybullet_data/kuka_iiwa/model.urdf``, 7 revolute joints, joint damping
0.5 N·m·s/rad in the file) is read as text; its relative mesh paths are made absolute, and a
fixed joint ``tool_joint`` with a child link ``tool`` is appended. The tool joint's origin is
the flange of link 7 (0.045 m along link 7's z axis, where its mesh ends), and it carries the
wrist force/torque sensor. Tool link frame = sensor frame "s": origin on the flange, z along
the tool towards the tip, axes parallel to link 7's.

Tool geometry (m, kg): a shaft of radius ``shaft_radius`` from the flange to a tip sphere of
radius ``tip_radius`` whose apex (the tool tip) is ``length`` from the flange. Only the tip
sphere has a collision shape, so every contact of the tool is a point contact at the tip.
Inertia: that of a uniform rod of the tool's length and shaft radius about its centre of mass.

Pure text; no simulator import.
"""

from __future__ import annotations

from pathlib import Path

from zenoh_teleop.common.config.errors import ConfigError

IIWA_RELATIVE_PATH = "kuka_iiwa/model.urdf"
FLANGE_OFFSET_M = 0.045  # link 7 frame origin to the flange face, along link 7's z axis
TOOL_JOINT_NAME = "tool_joint"
TOOL_LINK_NAME = "tool"


class ArmAssetError(ConfigError):
    """The iiwa URDF text does not have the expected structure."""


def tool_urdf_block(
    length_m: float, mass_kg: float, com_m: float, shaft_radius_m: float, tip_radius_m: float
) -> str:
    """URDF elements of the fixed tool joint and the tool link (see module docstring)."""
    r_s, r_t = shaft_radius_m, tip_radius_m
    shaft_len = length_m - r_t  # the shaft ends at the tip sphere's centre
    i_axial = 0.5 * mass_kg * r_s * r_s
    i_trans = mass_kg * (3.0 * r_s * r_s + length_m * length_m) / 12.0
    return f"""
  <joint name="{TOOL_JOINT_NAME}" type="fixed">
    <parent link="lbr_iiwa_link_7"/>
    <child link="{TOOL_LINK_NAME}"/>
    <origin rpy="0 0 0" xyz="0 0 {FLANGE_OFFSET_M!r}"/>
  </joint>
  <link name="{TOOL_LINK_NAME}">
    <inertial>
      <origin rpy="0 0 0" xyz="0 0 {com_m!r}"/>
      <mass value="{mass_kg!r}"/>
      <inertia ixx="{i_trans!r}" ixy="0" ixz="0" iyy="{i_trans!r}" iyz="0" izz="{i_axial!r}"/>
    </inertial>
    <visual>
      <origin rpy="0 0 0" xyz="0 0 {0.5 * shaft_len!r}"/>
      <geometry><cylinder radius="{r_s!r}" length="{shaft_len!r}"/></geometry>
      <material name="ToolGrey"><color rgba="0.6 0.6 0.65 1.0"/></material>
    </visual>
    <visual>
      <origin rpy="0 0 0" xyz="0 0 {shaft_len!r}"/>
      <geometry><sphere radius="{r_t!r}"/></geometry>
      <material name="TipRed"><color rgba="0.8 0.1 0.1 1.0"/></material>
    </visual>
    <collision>
      <origin rpy="0 0 0" xyz="0 0 {shaft_len!r}"/>
      <geometry><sphere radius="{r_t!r}"/></geometry>
    </collision>
  </link>
"""


def arm_urdf_text(iiwa_urdf: str, mesh_dir: Path, tool_block: str) -> str:
    """The iiwa URDF with absolute mesh paths under ``mesh_dir`` and ``tool_block`` appended."""
    if iiwa_urdf.count("</robot>") != 1 or 'filename="meshes/' not in iiwa_urdf:
        raise ArmAssetError("iiwa URDF: expected one </robot> and meshes under 'meshes/'")
    if 'name="lbr_iiwa_link_7"' not in iiwa_urdf:
        raise ArmAssetError("iiwa URDF: no link named lbr_iiwa_link_7 to mount the tool on")
    text = iiwa_urdf.replace('filename="meshes/', f'filename="{mesh_dir.as_posix()}/')
    return text.replace("</robot>", tool_block + "</robot>")
