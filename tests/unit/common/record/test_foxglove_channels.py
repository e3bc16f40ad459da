"""The Foxglove channels, logged into an MCAP file and read back with the schemas it carries."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

foxglove = pytest.importorskip("foxglove")
mcap_reader = pytest.importorskip("mcap.reader")

from zenoh_teleop.common.arm.arm_view_message import (  # noqa: E402
    ArmViewMessage,
    decode_arm_view,
    encode_arm_view,
)
from zenoh_teleop.common.arm.skeleton import Capsule  # noqa: E402
from zenoh_teleop.common.math.geometry import pose_from_rotvec  # noqa: E402
from zenoh_teleop.common.record.foxglove_channels import (  # noqa: E402
    CameraModel,
    FoxgloveChannels,
)
from zenoh_teleop.common.vision.camera import PinholeCamera  # noqa: E402
from zenoh_teleop.common.vision.image_message import ImageMessage  # noqa: E402


def _logged(tmp_path: Path, protobuf_class: Callable[[str, bytes], Any], log: Any) -> dict:
    """Run ``log(channels)`` into an MCAP file; topic -> decoded messages."""
    context = foxglove.Context()
    path = tmp_path / "out.mcap"
    writer = foxglove.open_mcap(str(path), context=context)
    camera = PinholeCamera.from_fov(160, 120, 70.0)
    points = np.array([[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]])
    channels = FoxgloveChannels(context, {"master": CameraModel(camera, points)})
    log(channels)
    channels.close()
    writer.close()
    out: dict[str, list[Any]] = {}
    with open(path, "rb") as f:
        for schema, channel, message in mcap_reader.make_reader(f).iter_messages():
            if schema.encoding == "protobuf":
                out.setdefault(channel.topic, []).append(
                    protobuf_class(schema.name, schema.data).FromString(message.data)
                )
    return out


def test_camera_transform_is_the_inverse_of_g_co(tmp_path: Path, protobuf_class: Any) -> None:
    g_co = pose_from_rotvec(np.array([0.1, -0.2, 1.5]), np.array([0.0, 0.0, 0.3]))
    got = _logged(tmp_path, protobuf_class, lambda ch: ch.estimate("master", g_co, 1_000))
    (tf,) = [t for m in got["/tf"] for t in m.transforms if t.child_frame_id == "master/camera_est"]
    assert tf.parent_frame_id == "master/target"
    q = np.array([tf.rotation.w, tf.rotation.x, tf.rotation.y, tf.rotation.z])
    assert np.linalg.norm(q) == pytest.approx(1.0)
    # camera origin in the target frame: -R^T p
    expected = -g_co[:3, :3].T @ g_co[:3, 3]
    got_p = np.array([tf.translation.x, tf.translation.y, tf.translation.z])
    np.testing.assert_allclose(got_p, expected, atol=1e-12)
    pose = got["/master/pose_est"][0].pose.position
    np.testing.assert_allclose([pose.x, pose.y, pose.z], g_co[:3, 3], atol=1e-12)


def test_predicted_corners_project_the_estimate(tmp_path: Path, protobuf_class: Any) -> None:
    g_co = pose_from_rotvec(np.array([0.0, 0.0, 1.0]), np.zeros(3))
    frame = ImageMessage(
        "master", 1.0, 0.0, 160, 120, g_co, np.array([0, 2]), np.array([[1.0, 2.0], [3.0, 4.0]]),
        b"",
    )  # fmt: skip

    def log(ch: FoxgloveChannels) -> None:
        ch.estimate("master", g_co, 1)
        ch.camera_frame(frame, 2)

    got = _logged(tmp_path, protobuf_class, log)
    detected, predicted = got["/master/corners"][0].points
    assert [(p.x, p.y) for p in detected.points] == [(1.0, 2.0), (3.0, 4.0)]
    camera = PinholeCamera.from_fov(160, 120, 70.0)
    pts = np.array([[-0.1, -0.1, 0.0], [0.1, 0.1, 0.0]])
    np.testing.assert_allclose(
        [(p.x, p.y) for p in predicted.points], camera.project(g_co, pts), atol=1e-9
    )
    assert "/master/image" not in got  # no JPEG (an analytic camera): no image message


def test_arm_frames_and_human_capsules(tmp_path: Path, protobuf_class: Any) -> None:
    g_tool = pose_from_rotvec(np.array([0.5, 0.1, 0.3]), np.array([3.0, 0.0, 0.0]))
    msg = ArmViewMessage(1.0, 0.5, g_tool, np.eye(4), np.eye(4), np.arange(24.0).reshape(8, 3))
    decoded = decode_arm_view(encode_arm_view(msg))
    assert decoded is not None
    capsule = Capsule([0.0, 1.0, 0.5], [0.6, 1.0, 0.5], 0.05, "forearm")

    def log(ch: FoxgloveChannels) -> None:
        ch.arm(decoded, 5)
        ch.human_capsules([capsule], 6)

    got = _logged(tmp_path, protobuf_class, log)
    frames = {t.child_frame_id: t for m in got["/tf"] for t in m.transforms}
    assert {"slave/base", "slave/tool", "slave/surface_est", "slave/surface_true"} <= set(frames)
    assert {f"slave/link{k}" for k in range(8)} <= set(frames)
    tool = frames["slave/tool"].translation
    np.testing.assert_allclose([tool.x, tool.y, tool.z], [0.5, 0.1, 0.3])
    (entity,) = got["/slave/human"][0].entities
    assert entity.frame_id == "slave/base"
    (cylinder,) = entity.cylinders
    assert (cylinder.size.x, cylinder.size.z) == pytest.approx((0.1, 0.6))
    np.testing.assert_allclose(
        [cylinder.pose.position.x, cylinder.pose.position.y, cylinder.pose.position.z],
        [0.3, 1.0, 0.5],
    )
    assert len(entity.spheres) == 2


def test_a_bad_arm_message_gives_none() -> None:
    msg = ArmViewMessage(1.0, 0.5, np.eye(4), np.eye(4), np.eye(4), np.zeros((2, 3)))
    good = encode_arm_view(msg)
    assert decode_arm_view(good) is not None
    assert decode_arm_view(good[:-3]) is None
    assert decode_arm_view(b"\x93\x01\x02\x03") is None
