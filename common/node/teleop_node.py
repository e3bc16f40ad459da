"""One teleoperation node (master or slave): a control period in :meth:`TeleopNode.tick`.

The node wires a PyBullet world, a feature source, a visual motion observer, a bilateral
controller and the model of what touches its robot (the operator on the master, the
environment on the slave). It knows nothing about how messages travel: the runtime calls
:meth:`deliver` with the bytes that arrived and sends the bytes :meth:`tick` returns. The
same node therefore runs in the real-time distributed runtime and in the lockstep
simulated-time runtime.

Per tick (period ``dt = 1/control_hz``): take a frame if one is due and correct the
observer; read the camera's body velocity (odometry); compute the control wrench from the
estimate and the newest peer state; add the external wrench; step the physics
``physics_hz/control_hz`` times; propagate the observer; return the state message.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from zenoh_teleop.common.bilateral.control import RobotState
from zenoh_teleop.common.bilateral.endpoint import CouplingEndpoint
from zenoh_teleop.common.bilateral.messages import Role, peer_of
from zenoh_teleop.common.bilateral.models import Wrench
from zenoh_teleop.common.config import Scenario
from zenoh_teleop.common.math.geometry import (
    Array,
    Floats,
    RigidMotion,
    pose_from_rotvec,
    rt_matrix,
    so3_log,
    so3_log_rows,
)
from zenoh_teleop.common.node.base import (
    CameraSnapshot,
    EndpointNode,
    ExternalWrench,
    FeatureSource,
    NodeCounters,
    RobotWorld,
    TelemetrySink,
)
from zenoh_teleop.common.vision.camera import FeatureFrame, PinholeCamera
from zenoh_teleop.common.vision.observer import VisualMotionObserver


def initial_pose(scenario: Scenario, role: Role) -> Array:
    """True initial ``g_co`` of a role from ``[initial]``."""
    init = scenario.initial
    if role == "master":
        return pose_from_rotvec(np.array(init.master_p_co), np.array(init.master_zeta_co))
    return pose_from_rotvec(np.array(init.slave_p_co), np.array(init.slave_zeta_co))


def target_points(scenario: Scenario) -> Array:
    """Target feature points (n, 3) in the object frame (they lie in its x-y plane)."""
    pts = np.array(scenario.target.points_m, dtype=float)
    return np.column_stack([pts, np.zeros(len(pts))])


def make_camera(scenario: Scenario) -> PinholeCamera:
    cam = scenario.camera
    return PinholeCamera.from_fov(cam.width, cam.height, cam.vertical_fov_deg)


class TeleopNode(EndpointNode):
    """A master or slave quadrotor node. Owns its world; call :meth:`close` when done."""

    def __init__(
        self,
        role: Role,
        sid: str,
        scenario: Scenario,
        world: RobotWorld,
        features: FeatureSource,
        external: ExternalWrench,
        wall_clock: Callable[[], float],
        telemetry: TelemetrySink | None = None,
    ) -> None:
        self.role = role
        self.peer_role = peer_of(role)
        self.scenario = scenario
        self.world = world
        self.features = features
        # a camera worker's next render request waits until the tick's message is out
        self._send_held: Callable[[], None] | None = getattr(features, "send_held", None)
        self.external = external
        self._wall = wall_clock
        self._telemetry = telemetry
        run = scenario.run
        self.dt_s = 1.0 / run.control_hz
        self.substeps = round(run.physics_hz / run.control_hz)
        self.frame_period_s = 1.0 / scenario.camera.rate_hz
        self.telemetry_period_s = 1.0 / run.telemetry_hz
        g0 = world.relative_pose()
        err = pose_from_rotvec(
            np.array(scenario.observer.initial_error_p),
            np.array(scenario.observer.initial_error_zeta),
        )
        self.observer = VisualMotionObserver(
            camera=features.camera,
            target_points_o=features.points_o,
            gain=np.array(scenario.observer.K_e),
            g_co_initial=g0 @ err,
            min_points=scenario.observer.min_points,
        )
        g_est = self.observer.g_co
        self._V_meas: Floats = world.body_velocity()  # V^b_wc, m/s and rad/s
        self.endpoint = CouplingEndpoint(
            role,
            sid,
            scenario,
            scenario.robot.mass_kg,
            scenario.robot.inertia,
            run.control_hz,
            wall_clock,
            RobotState(
                tuple(g_est[:3, 3].tolist()),
                tuple(so3_log(g_est[:3, :3]).tolist()),
                tuple(self._V_meas[:3]),
                tuple(self._V_meas[3:]),
            ),
        )
        self.counters = NodeCounters()
        self._next_frame_s = 0.0
        self._next_row_s = 0.0
        self._feature_count = 0
        self._measured_velocity = scenario.observer.velocity == "measured"
        n_snap = scenario.camera.snapshots if hasattr(features, "last_image") else 0
        self._snapshot_times = [k * run.duration_s / max(n_snap, 1) for k in range(n_snap)]
        self.camera_snapshots: list[CameraSnapshot] = []
        self.last_external = Wrench((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        self._last_frame: FeatureFrame | None = None
        self._points_stream: Any = None  # (FrameStreamer, _LatestPayload) of stream_points()

    def stream_points(self, stream_hz: float) -> None:
        """Stream the camera's detected points (no image) at ``stream_hz`` (Hz of the node's
        clock) as the side output ``<role>/image``: the analytic camera's viewer stream."""
        from zenoh_teleop.common.sim.frame_stream import FrameStreamer

        latest = _LatestPayload()
        self._points_stream = (FrameStreamer(latest, self.role, stream_hz, self._wall), latest)

    def side_outputs(self) -> Mapping[str, Callable[[], bytes | None]]:
        if self._points_stream is None:
            return {}
        return {f"{self.role}/image": self._points_payload}

    def _points_payload(self) -> bytes | None:
        streamer, latest = self._points_stream
        frame, t = self._last_frame, self.world.time_s
        if frame is None or not streamer.due(t):
            return None
        cam = self.scenario.camera
        streamer.offer(t, self.world.relative_pose(), frame, None, (cam.width, cam.height))
        return latest.take()

    @property
    def t_s(self) -> float:
        """Node (simulated) time: the physics time of its world (s)."""
        return self.world.time_s

    @property
    def status_p_co(self) -> Floats:
        """The estimated target position in the camera frame (m), for status lines."""
        return self.observer.g_co[:3, 3]

    def tick(self) -> bytes:
        """One control period; returns the encoded outgoing state message."""
        world = self.world
        t = world.time_s
        g_true = world.relative_motion()
        if t + 1e-9 >= self._next_frame_s:
            self._take_frame(t, g_true)
        V_meas = self._V_meas
        est = self.observer.estimate(V_meas)
        if self._measured_velocity:
            v0, v1, v2, w0, w1, w2 = V_meas
            own = RobotState(est.p_co, est.zeta_co, (v0, v1, v2), (w0, w1, w2))
        else:
            own = RobotState(est.p_co, est.zeta_co, est.v, est.omega)
        control = self.endpoint.control(own, self.dt_s)
        external = self.external.wrench(t, g_true, V_meas)
        (f0, f1, f2), (ef0, ef1, ef2) = control.force, external.force
        (t0, t1, t2), (et0, et1, et2) = control.torque, external.torque
        world.apply_body_wrench((f0 + ef0, f1 + ef1, f2 + ef2), (t0 + et0, t1 + et1, t2 + et2))
        world.step(self.substeps)
        V_next = world.body_velocity()
        # trapezoidal odometry over the period: the observer sees the mean body velocity
        self.observer.predict(tuple(map(_midpoint, V_meas, V_next)), self.dt_s)
        self._V_meas = V_next
        self.last_external = external
        self.counters.ticks += 1
        self.endpoint.check_stability(t, own)
        if self._telemetry is not None and t + 1e-9 >= self._next_row_s:
            self._next_row_s += self.telemetry_period_s
            self._telemetry(self._row(t, g_true, own))
        return self.endpoint.message(t, own, external)

    def _take_frame(self, t: float, g_true: RigidMotion) -> None:
        """Capture the frame due at ``t`` (s) and correct the observer with it."""
        frame = self.features.capture(rt_matrix(g_true), t)
        self._last_frame = frame
        self._feature_count = frame.count
        if self._snapshot_times and t + 1e-9 >= self._snapshot_times[0]:
            self._take_snapshot(frame)
        self.observer.correct(frame)
        self.counters.frames += 1
        self.counters.frames_without_features = self.observer.frames_without_features
        self._next_frame_s += self.frame_period_s

    def _take_snapshot(self, frame: FeatureFrame) -> None:
        """Keep the frame's image with detected and predicted (before correction) points."""
        self._snapshot_times.pop(0)
        image = getattr(self.features, "last_image", None)
        if image is None:
            return
        pts = self.features.points_o[frame.ids]
        predicted = self.observer.camera.project(self.observer.g_co, pts) if pts.size else pts
        self.camera_snapshots.append(
            CameraSnapshot(self.world.time_s, image.copy(), frame.pixels.copy(), predicted)
        )

    def _row(self, t: float, g_true: RigidMotion, own: RobotState) -> dict[str, object]:
        (row0, row1, row2), p_true = g_true
        return {
            "t": t,
            "wall": self._wall(),
            "p_co": list(map(float, own.p_co)),
            "zeta_co": list(map(float, own.zeta_co)),
            "p_co_true": list(p_true),
            "zeta_co_true": list(so3_log_rows(row0, row1, row2)),
            "f_ext": list(map(float, self.last_external.force)),
            "tau_ext": list(map(float, self.last_external.torque)),
            "n_features": self._feature_count,
            **self.endpoint.telemetry_columns(own),
        }

    def after_publish(self) -> None:
        if self._send_held is not None:
            self._send_held()

    def close(self) -> None:
        self.world.close()


def _midpoint(a: float, b: float) -> float:
    return 0.5 * (a + b)


class _LatestPayload:
    """An image sink that keeps the last payload put until it is taken."""

    def __init__(self) -> None:
        self._payload: bytes | None = None

    def put(self, payload: bytes) -> None:
        self._payload = payload

    def take(self) -> bytes | None:
        payload, self._payload = self._payload, None
        return payload

    def close(self) -> None:
        self._payload = None


def build_node(
    role: Role,
    sid: str,
    scenario: Scenario,
    external: ExternalWrench,
    wall_clock: Callable[[], float],
    telemetry: TelemetrySink | None = None,
    node_cls: type[TeleopNode] = TeleopNode,
    image_stream: Any = None,
) -> TeleopNode:
    """A node with its PyBullet quadrotor world and its camera (analytic or rendered).

    ``node_cls``: a subclass of :class:`TeleopNode` to build instead (the live master).
    ``image_stream`` (a :class:`common.sim.frame_stream.ImageStream`, real time only): the
    camera worker streams its images there; an analytic camera streams its points as the
    side output ``<role>/image`` instead (rendered in the tick: no stream).

    A rendered camera with ``[camera] worker`` renders in its own process, one frame late
    (see :mod:`zenoh_teleop.common.sim.camera_worker`); the node's ``close()`` stops that process.
    """
    # imported here so that the pure modules above never pull in pybullet or cv2
    from zenoh_teleop.common.sim.quadrotor import QuadrotorSpec, QuadrotorWorld

    robot, cam = scenario.robot, scenario.camera
    spec = QuadrotorSpec(
        mass_kg=robot.mass_kg, inertia_kgm2=robot.inertia, physics_hz=scenario.run.physics_hz
    )
    rng = np.random.default_rng([scenario.run.seed, ROLE_SEED_OFFSET[role]])
    features: FeatureSource
    node_world: RobotWorld
    if cam.mode == "rendered":
        from zenoh_teleop.common.sim.rendered_camera import RenderedFeatureSource
        from zenoh_teleop.common.vision.markers import corner_points

        layout = marker_layout(scenario)
        g0 = initial_pose(scenario, role)
        render_spec = rendered_camera_spec(scenario)
        world = QuadrotorWorld(spec, corner_points(layout), g0)
        node_world = world
        if cam.worker:
            from zenoh_teleop.common.sim.camera_worker import WorkerFeatureSource, WorldWithCamera

            try:
                worker = WorkerFeatureSource(
                    layout, render_spec, rng, g0, name=f"{role} camera", stream=image_stream
                )
            except BaseException:
                world.close()
                raise
            features, node_world = worker, WorldWithCamera(world, worker)
        else:
            features = RenderedFeatureSource(world, layout, render_spec, rng)
    else:
        from zenoh_teleop.common.sim.features import AnalyticFeatureSource

        points = target_points(scenario)
        world = QuadrotorWorld(spec, points, initial_pose(scenario, role))
        true_camera = make_camera(scenario)
        features = AnalyticFeatureSource(
            true_camera,
            points,
            cam.noise_px,
            rng,
            observer_camera=true_camera.with_calibration_error(
                cam.calibration_error_focal, cam.calibration_error_principal_px
            ),
        )
        node_world = world
    try:
        node = node_cls(role, sid, scenario, node_world, features, external, wall_clock, telemetry)
        if image_stream is not None and cam.mode == "analytic" and image_stream.stream_hz > 0:
            node.stream_points(image_stream.stream_hz)
        return node
    except BaseException:
        node_world.close()  # a camera worker must not outlive a node that failed to build
        raise


def rendered_camera_spec(scenario: Scenario) -> Any:
    """The :class:`~common.sim.rendered_camera.RenderedCameraSpec` of ``[camera]``."""
    from zenoh_teleop.common.sim.rendered_camera import RenderedCameraSpec

    cam = scenario.camera
    return RenderedCameraSpec(
        width=cam.width,
        height=cam.height,
        vertical_fov_deg=cam.vertical_fov_deg,
        noise_px=cam.noise_px,
        image_noise_std=cam.image_noise_std,
        distortion=cam.distortion,
        calibration_error_focal=cam.calibration_error_focal,
        calibration_error_principal_px=cam.calibration_error_principal_px,
    )


def marker_layout(scenario: Scenario) -> Any:
    """The ArUco layout of ``[target]`` (rendered camera)."""
    from zenoh_teleop.common.config import ConfigError
    from zenoh_teleop.common.vision.markers import MarkerLayout, MarkerLayoutError

    target = scenario.target
    try:
        return MarkerLayout(
            dictionary=target.marker_dictionary,
            ids=target.marker_ids,
            centers_m=tuple((float(c[0]), float(c[1])) for c in target.marker_centers_m),
            size_m=target.marker_size_m,
        )
    except MarkerLayoutError as exc:
        raise ConfigError(f"target markers: {exc}") from exc


ROLE_SEED_OFFSET = {"master": 1, "slave": 2}
