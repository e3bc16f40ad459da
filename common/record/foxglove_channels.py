"""A run's data as Foxglove messages (foxglove-sdk's protobuf schemas) on one set of channels.

One :class:`FoxgloveChannels` is created in a ``foxglove.Context``; whatever sink that context
feeds (the live WebSocket server of ``teleop view``, an MCAP writer of ``teleop export``)
receives the same topics and schemas. Channels (``<role>`` is ``master`` or ``slave``):

================================  ============================  =================================
topic                             schema                        what
================================  ============================  =================================
``/tf``                           ``foxglove.FrameTransforms``  ``world -> <role>/target`` (each
                                                                robot's world side by side, 1 m
                                                                apart), ``<role>/target ->
                                                                <role>/camera`` (true) and
                                                                ``-> <role>/camera_est``
                                                                (observer's estimate)
``/<role>/pose_est``              ``foxglove.PoseInFrame``      estimated target pose ``g_co`` in
                                                                ``<role>/camera`` (m)
``/<role>/pose_true``             ``foxglove.PoseInFrame``      true ``g_co`` (m)
``/<role>/image``                 ``foxglove.CompressedImage``  the camera's grey JPEG
``/<role>/corners``               ``foxglove.ImageAnnotations`` detected (green) and predicted
                                                                from the estimate (red) points, px
``/<role>/wrench``                JSON                          ``f_ext`` (N), ``tau_ext`` (N m):
                                                                the operator's on the master, the
                                                                environment's on the slave;
                                                                control ``f_ctrl``, ``tau_ctrl``
``/<role>/status``                JSON                          mode, gain, delays of the node
``/link/delay``                   JSON                          ``m2s_ms``, ``s2m_ms`` per direction
================================  ============================  =================================

Frames: ``g_co`` maps target (object) coordinates to camera coordinates (OpenCV camera axes);
a FrameTransform gives the child frame's pose in its parent, so ``target -> camera`` carries
``g_co⁻¹``. Log times are Unix ns.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import foxglove
import numpy as np
from foxglove.channels import (
    CompressedImageChannel,
    FrameTransformsChannel,
    ImageAnnotationsChannel,
    PoseInFrameChannel,
    SceneUpdateChannel,
)
from foxglove.messages import (
    Color,
    CompressedImage,
    CylinderPrimitive,
    FrameTransform,
    FrameTransforms,
    ImageAnnotations,
    Point2,
    PointsAnnotation,
    PointsAnnotationType,
    Pose,
    PoseInFrame,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    Vector3,
)

from zenoh_teleop.common.arm.arm_view_message import ArmViewMessage
from zenoh_teleop.common.arm.skeleton import Capsule
from zenoh_teleop.common.math.geometry import Array, make_pose, pose_from_rotvec
from zenoh_teleop.common.math.quaternion import quat_from_matrix
from zenoh_teleop.common.vision.camera import PinholeCamera
from zenoh_teleop.common.vision.image_message import ImageMessage

ROLES = ("master", "slave")
WORLD = "world"
TARGET_OFFSET_M = {"master": (-0.5, 0.0, 0.0), "slave": (0.5, 0.0, 0.0)}  # in world, m
_SKIN = Color(r=0.85, g=0.65, b=0.5, a=0.8)
_GREEN = Color(r=0.1, g=0.9, b=0.2, a=1.0)
_RED = Color(r=0.95, g=0.2, b=0.15, a=1.0)
_JSON_OBJECT = {"type": "object", "additionalProperties": True}


@dataclass(frozen=True)
class CameraModel:
    """What the viewer needs to predict a robot's corners: the observer's intrinsics and the
    target's points (n, 3) in the object frame (m)."""

    camera: PinholeCamera
    points_o: Array


def _timestamp(log_ns: int) -> Timestamp:
    return Timestamp(sec=log_ns // 1_000_000_000, nsec=log_ns % 1_000_000_000)


def _parts(g: Array) -> tuple[Vector3, Quaternion]:
    w, x, y, z = (float(v) for v in quat_from_matrix(g[:3, :3]))
    p = g[:3, 3]
    return Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])), Quaternion(x=x, y=y, z=z, w=w)


def _pose(g: Array) -> Pose:
    position, orientation = _parts(g)
    return Pose(position=position, orientation=orientation)


def _transform(parent: str, child: str, g_parent_child: Array, log_ns: int) -> FrameTransform:
    translation, rotation = _parts(g_parent_child)
    return FrameTransform(
        timestamp=_timestamp(log_ns),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=translation,
        rotation=rotation,
    )


def _inverse(g: Array) -> Array:
    out = np.eye(4)
    out[:3, :3] = g[:3, :3].T
    out[:3, 3] = -g[:3, :3].T @ g[:3, 3]
    return out


def _finite(values: Sequence[float]) -> list[float | None]:
    return [float(v) if math.isfinite(float(v)) else None for v in values]


class FoxgloveChannels:
    """The channels of one run in ``context``; ``cameras`` (role -> :class:`CameraModel`)
    enables the predicted corners."""

    def __init__(
        self, context: foxglove.Context, cameras: Mapping[str, CameraModel] | None = None
    ) -> None:
        self.cameras = dict(cameras or {})
        self.tf = FrameTransformsChannel("/tf", context=context)
        self.pose_est = {r: PoseInFrameChannel(f"/{r}/pose_est", context=context) for r in ROLES}
        self.pose_true = {r: PoseInFrameChannel(f"/{r}/pose_true", context=context) for r in ROLES}
        self.image = {r: CompressedImageChannel(f"/{r}/image", context=context) for r in ROLES}
        self.corners = {r: ImageAnnotationsChannel(f"/{r}/corners", context=context) for r in ROLES}
        self.wrench = {
            r: foxglove.Channel(f"/{r}/wrench", schema=_JSON_OBJECT, context=context) for r in ROLES
        }
        self.status = {
            r: foxglove.Channel(f"/{r}/status", schema=_JSON_OBJECT, context=context) for r in ROLES
        }
        self.delay = foxglove.Channel("/link/delay", schema=_JSON_OBJECT, context=context)
        self.human = SceneUpdateChannel("/slave/human", context=context)
        self._g_est: dict[str, Array] = {}

    def close(self) -> None:
        channels: list[Any] = [
            self.tf,
            self.human,
            self.delay,
            *self.pose_est.values(),
            *self.pose_true.values(),
            *self.image.values(),
            *self.corners.values(),
            *self.wrench.values(),
            *self.status.values(),
        ]
        for channel in channels:
            channel.close()

    # -------------------------------------------------------------- poses

    def _target(self, role: str, log_ns: int) -> FrameTransform:
        g = np.eye(4)
        g[:3, 3] = TARGET_OFFSET_M[role]
        return _transform(WORLD, f"{role}/target", g, log_ns)

    def estimate(self, role: str, g_co_est: Array, log_ns: int) -> None:
        """The observer's estimate: ``/tf`` (target -> camera_est) and ``/<role>/pose_est``."""
        self._g_est[role] = g_co_est
        transforms = [
            self._target(role, log_ns),
            _transform(f"{role}/target", f"{role}/camera_est", _inverse(g_co_est), log_ns),
        ]
        self.tf.log(FrameTransforms(transforms=transforms), log_time=log_ns)
        self.pose_est[role].log(
            PoseInFrame(
                timestamp=_timestamp(log_ns), frame_id=f"{role}/camera", pose=_pose(g_co_est)
            ),
            log_time=log_ns,
        )

    def truth(self, role: str, g_co_true: Array, log_ns: int) -> None:
        """The true pose: ``/tf`` (target -> camera) and ``/<role>/pose_true``."""
        transforms = [
            self._target(role, log_ns),
            _transform(f"{role}/target", f"{role}/camera", _inverse(g_co_true), log_ns),
        ]
        self.tf.log(FrameTransforms(transforms=transforms), log_time=log_ns)
        self.pose_true[role].log(
            PoseInFrame(
                timestamp=_timestamp(log_ns), frame_id=f"{role}/camera", pose=_pose(g_co_true)
            ),
            log_time=log_ns,
        )

    # -------------------------------------------------------------- camera

    def camera_frame(self, msg: ImageMessage, log_ns: int) -> None:
        """A streamed frame: its true pose, its JPEG (if any) and its corner annotations."""
        role = msg.role
        self.truth(role, msg.g_co_true, log_ns)
        stamp = _timestamp(log_ns)
        if msg.jpeg:
            self.image[role].log(
                CompressedImage(
                    timestamp=stamp, frame_id=f"{role}/camera", data=msg.jpeg, format="jpeg"
                ),
                log_time=log_ns,
            )
        points = [self._points(msg.pixels_px, _GREEN, stamp)]
        model, g_est = self.cameras.get(role), self._g_est.get(role)
        if model is not None and g_est is not None and msg.ids.size:
            predicted = model.camera.project(g_est, model.points_o[msg.ids])
            points.append(self._points(predicted, _RED, stamp))
        self.corners[role].log(ImageAnnotations(points=points), log_time=log_ns)

    @staticmethod
    def _points(pixels: Array, color: Color, stamp: Timestamp) -> PointsAnnotation:
        return PointsAnnotation(
            timestamp=stamp,
            type=PointsAnnotationType.Points,
            points=[Point2(x=float(u), y=float(v)) for u, v in np.asarray(pixels).reshape(-1, 2)],
            outline_color=color,
            thickness=4.0,
        )

    # -------------------------------------------------------------- the arm (paper B)

    def arm(self, msg: ArmViewMessage, log_ns: int) -> None:
        """``/tf``: ``world -> slave/base`` (the arm's world frame), and from it the tool tip,
        the estimated and the true surface frame and each link's origin."""
        base = np.eye(4)
        base[:3, 3] = TARGET_OFFSET_M["slave"]
        transforms = [
            _transform(WORLD, "slave/base", base, log_ns),
            _transform("slave/base", "slave/tool", msg.g_w_tool, log_ns),
            _transform("slave/base", "slave/surface_est", msg.g_w_surface_est, log_ns),
            _transform("slave/base", "slave/surface_true", msg.g_w_surface_true, log_ns),
        ]
        for k, p in enumerate(msg.links_p_w):
            transforms.append(
                _transform("slave/base", f"slave/link{k}", make_pose(np.eye(3), p), log_ns)
            )
        self.tf.log(FrameTransforms(transforms=transforms), log_time=log_ns)

    def human_capsules(self, capsules: Sequence[Capsule], log_ns: int) -> None:
        """``/slave/human``: the tracked human's capsules (cylinder + end spheres) in the arm's
        world frame ``slave/base``."""
        cylinders, spheres = [], []
        for c in capsules:
            axis = c.b - c.a
            length = float(np.linalg.norm(axis))
            d = 2.0 * c.radius_m
            for end in (c.a, c.b):
                spheres.append(
                    SpherePrimitive(
                        pose=_pose(make_pose(np.eye(3), end)),
                        size=Vector3(x=d, y=d, z=d),
                        color=_SKIN,
                    )
                )
            if length > 1e-9:
                cylinders.append(
                    CylinderPrimitive(
                        pose=_pose(make_pose(_z_to(axis / length), 0.5 * (c.a + c.b))),
                        size=Vector3(x=d, y=d, z=length),
                        bottom_scale=1.0,
                        top_scale=1.0,
                        color=_SKIN,
                    )
                )
        entity = SceneEntity(
            timestamp=_timestamp(log_ns),
            frame_id="slave/base",
            id="human",
            cylinders=cylinders,
            spheres=spheres,
        )
        self.human.log(SceneUpdate(entities=[entity]), log_time=log_ns)

    # -------------------------------------------------------------- scalars

    def wrenches(self, role: str, values: Mapping[str, Sequence[float]], log_ns: int) -> None:
        """``/<role>/wrench``: named force/torque vectors (N, N m)."""
        self.wrench[role].log({k: _finite(v) for k, v in values.items()}, log_time=log_ns)

    def node_status(self, role: str, status: Mapping[str, Any], log_ns: int) -> None:
        self.status[role].log(dict(status), log_time=log_ns)

    def delays(self, m2s_ms: float | None, s2m_ms: float | None, log_ns: int) -> None:
        """``/link/delay``: the newest delay per direction (ms; None if unknown)."""
        self.delay.log({"m2s_ms": m2s_ms, "s2m_ms": s2m_ms}, log_time=log_ns)


def _z_to(direction: Array) -> Array:
    """A rotation whose z axis is the unit vector ``direction``."""
    z = np.asarray(direction, dtype=float)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def pose_from_row(p: Sequence[float], zeta: Sequence[float]) -> Array | None:
    """``g_co`` from a position (m) and rotation vector (rad); None if any value is NaN."""
    p_a, z_a = np.asarray(p, dtype=float), np.asarray(zeta, dtype=float)
    if (
        p_a.shape != (3,)
        or z_a.shape != (3,)
        or not (np.all(np.isfinite(p_a)) and np.all(np.isfinite(z_a)))
    ):
        return None
    return pose_from_rotvec(p_a, z_a)
