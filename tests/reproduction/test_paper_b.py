"""Paper B's results reproduced on the PyBullet arm (KUKA iiwa, torque control at 1 kHz, F/T
noise 0.05 N / 2 mN·m, a 46000 N/m surface with 8 landmarks, a fixed camera 1.06 m away with
0.5 px pixel noise), with :class:`zenoh_teleop.common.arm.controller.ArmController` in the loop.

The press task is the paper's (Section 6.1): after a 0.5 s rest, approach the surface centre
to a 1 cm stand-off (0.05 m/s, 0.05 m/s²), press 5 mm past the *estimated* surface along its
estimated normal at 0.01 m/s (trapezoidal), hold 2 s. Gains: the paper's impedance (M_p = 40,
D_p = 26.3, K_p = 10200, M_o = 15, D_o = 17.4, K_o = 3) and EKF (R, Q of Section 6.1).

Figures measured here (seed 0; `pytest -s` prints them):

* nominal (perfect estimate): 41.7 N = K_p K_e/(K_p + K_e) x 5 mm (series springs);
* camera told 2.5 mm off along its optical axis and 0.57° about its y axis: vision-only
  53.52 N (+28 %), fused 41.16 N (error 0.58 N, ~20x smaller); the estimated normal's error
  drops from 0.30° to 0.19° and the mean contact moment about the tip with it (the same
  figures come from ``teleop run arm-press --set arm.estimator=vision|fused``);
* the fused filter told the surface is rigid (as the paper assumes) instead of its 46000 N/m:
  ~51 N = K_p x 5 mm, since the filter then places the plane at the pressed tip.

Paper: vision-only ≈ 65 N against a 50 N target, fused "very close" to 50 N. The paper's
50 N is K_p x 5 mm on a surface it treats as rigid: our fused-rigid run gives exactly that;
with the stiffness known the fused run matches the perfect-estimate nominal instead. The
vision-only excess (+28 % here, +30 % in the paper) is set by the calibration error chosen.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from zenoh_teleop.common.arm.controller import ArmControllerSpec
from zenoh_teleop.common.arm.human import ScriptedHuman
from zenoh_teleop.common.arm.skeleton import AvoidanceSpec
from zenoh_teleop.common.sim.arm import ArmWorld, ArmWorldSpec, CameraSpec, SurfaceSpec
from zenoh_teleop.slave.arm_task import ArmTaskResult, line_plan_world, run_arm_task, run_press_task

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]

K_P = 10200.0
K_E = 46000.0
DEPTH = 0.005
SERIES_FORCE = K_P * K_E / (K_P + K_E) * DEPTH  # 41.74 N
CALIBRATION_ERROR = CameraSpec(
    pose_error_translation_m=(0.0, 0.0, 0.0025), pose_error_rotvec_rad=(0.0, 0.01, 0.0)
)
# the controller's initial estimate: 1 cm and ~2.3° off
ESTIMATE_ERROR = {"estimate_error_m": (0.006, -0.005, 0.006),
                  "estimate_error_rotvec_rad": (0.03, -0.02, 0.01)}  # fmt: skip


def hold_window(r: ArmTaskResult, length_s: float = 1.5) -> tuple[float, float]:
    end = r.phases["release"]
    return end - length_s, end


def steady_force(r: ArmTaskResult) -> float:
    return r.mean("normal_force_n", *hold_window(r))


def press(estimator: str, camera: CameraSpec | None = None, **fields: object) -> ArmTaskResult:
    spec = ArmControllerSpec(estimator=estimator, **fields)  # type: ignore[arg-type]
    world = ArmWorldSpec() if camera is None else ArmWorldSpec(camera=camera)
    errors = {} if estimator == "fixed" else ESTIMATE_ERROR
    return run_press_task(world, spec, **errors)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def nominal() -> ArmTaskResult:
    return press("fixed")


@pytest.fixture(scope="module")
def miscalibrated() -> dict[str, ArmTaskResult]:
    return {
        "vision": press("vision", CALIBRATION_ERROR),
        "fused": press("fused", CALIBRATION_ERROR, contact_stiffness_npm=K_E),
    }


# -- 1. the EKF converges to the true surface pose ---------------------------------------------


def test_ekf_converges_to_the_true_surface_pose() -> None:
    """Vision only, calibrated camera, from 1 cm / 2.3° off: over the last second of the
    approach the origin is within 1 mm on average and 2 mm at worst, the rotation within
    0.15°, the plane's offset within 1 mm and its normal within 0.1° (the jitter is along the
    camera's optical axis, 1.06 m away, 0.5 px pixel noise)."""
    r = run_press_task(ArmWorldSpec(), ArmControllerSpec(estimator="vision"), **ESTIMATE_ERROR,
                       until="press")  # type: ignore[arg-type]  # fmt: skip
    m = r.window(r.phases["press"] - 1.0, r.phases["press"])
    pos, rot = r.estimate_position_error_m[m], r.estimate_rotation_error_rad[m]
    print(f"\nEKF vision: |Δo| mean {pos.mean() * 1e3:.2f} max {pos.max() * 1e3:.2f} mm, "
          f"rotation max {math.degrees(rot.max()):.3f}°, plane offset max "
          f"{np.abs(r.plane_offset_error_m[m]).max() * 1e3:.2f} mm")  # fmt: skip
    assert pos.mean() < 1e-3 and pos.max() < 2e-3
    assert math.degrees(rot.max()) < 0.15
    assert np.abs(r.plane_offset_error_m[m]).max() < 1e-3
    assert math.degrees(r.plane_normal_error_rad[m].max()) < 0.1


def test_fused_filter_in_contact_pins_the_plane(miscalibrated: dict[str, ArmTaskResult]) -> None:
    r = miscalibrated["fused"]
    m = r.window(*hold_window(r))
    offset = r.plane_offset_error_m[m]
    print(f"\nfused in contact: plane offset {offset.mean() * 1e6:.0f} ± "
          f"{offset.std() * 1e6:.0f} µm")  # fmt: skip
    assert abs(offset.mean()) < 1e-4 and offset.std() < 1e-4


# -- 2. the paper's comparison: vision only vs vision + force + joints -------------------------


def test_fused_estimate_removes_the_force_error_of_a_miscalibrated_camera(
    nominal: ArmTaskResult, miscalibrated: dict[str, ArmTaskResult]
) -> None:
    """Vision-only presses 25-35 % too hard; the fused error is at least 3x smaller (see the
    module docstring for the figures and the paper's)."""
    f_nom = steady_force(nominal)
    f_vis, f_fus = (steady_force(miscalibrated[k]) for k in ("vision", "fused"))
    moments = {k: r.mean("contact_moment_nm", *hold_window(r)) for k, r in miscalibrated.items()}
    normals = {
        k: math.degrees(float(np.mean(r.plane_normal_error_rad[r.window(*hold_window(r))])))
        for k, r in miscalibrated.items()
    }
    print(f"\npress 5 mm: nominal {f_nom:.2f} N, vision-only {f_vis:.2f} N "
          f"(normal error {normals['vision']:.2f}°, moment {moments['vision'] * 1e3:.2f} mN·m), "
          f"fused {f_fus:.2f} N (normal error {normals['fused']:.2f}°, moment "
          f"{moments['fused'] * 1e3:.2f} mN·m)")  # fmt: skip
    assert f_nom == pytest.approx(SERIES_FORCE, rel=0.01)
    assert 1.25 <= f_vis / f_nom <= 1.35
    assert abs(f_fus - f_nom) * 3.0 <= abs(f_vis - f_nom)
    assert normals["fused"] < normals["vision"]
    assert moments["fused"] < moments["vision"]


def test_fused_with_a_rigid_surface_assumption_presses_kp_times_the_depth() -> None:
    """The paper's reading: told the surface is rigid, the filter puts the plane at the pressed
    tip, so the impedance sees a rigid wall: K_p x 5 mm = 51 N (paper: close to 50 N)."""
    r = press("fused", CALIBRATION_ERROR)
    f = steady_force(r)
    print(f"\nfused, rigid-surface assumption: {f:.2f} N (K_p x 5 mm = {K_P * DEPTH:.1f} N)")
    assert f == pytest.approx(K_P * DEPTH, rel=0.03)


# -- 3. impedance --------------------------------------------------------------------------------


def test_free_space_tracking_and_the_impedance_laws_in_contact(nominal: ArmTaskResult) -> None:
    """Free space: the tip within 0.1 mm of the planned path. Hold: the force equals K_p times
    the reference's penetration below the actual tip, and the series law, within 5 %."""
    r = nominal
    free = r.window(0.0, r.phases["press"])
    err = np.linalg.norm(r.tool_p[free] - r.planned_p[free], axis=1)
    m = r.window(*hold_window(r))
    f = steady_force(r)
    spring = K_P * float(np.mean(r.planned_depth_m[m] - r.depth_m[m]))
    print(f"\nimpedance: free-space error max {err.max() * 1e6:.1f} µm; hold force {f:.3f} N, "
          f"K_p x (p_tip - p_d) {spring:.3f} N, series {SERIES_FORCE:.3f} N")  # fmt: skip
    assert err.max() < 1e-4
    assert f == pytest.approx(spring, rel=0.05)
    assert f == pytest.approx(SERIES_FORCE, rel=0.05)


def test_ramped_reference_has_no_impact_spike_and_a_step_has(nominal: ArmTaskResult) -> None:
    """Peak force under the trapezoidal press: below 1.1 x the steady force; a step of the
    reference from the stand-off to the goal exceeds that bound (here by ~2.5x)."""
    stepped = run_press_task(ArmWorldSpec(), ArmControllerSpec(estimator="fixed"),
                             step_press=True)  # fmt: skip
    f_ramp, f_step = steady_force(nominal), steady_force(stepped)
    peak_ramp, peak_step = nominal.normal_force_n.max(), stepped.normal_force_n.max()
    print(f"\nimpact: ramped peak {peak_ramp:.1f} N (steady {f_ramp:.1f}), step peak "
          f"{peak_step:.1f} N (steady {f_step:.1f})")  # fmt: skip
    assert peak_ramp < 1.1 * f_ramp
    assert peak_step > 1.1 * f_step
    assert np.abs(np.diff(nominal.tau, axis=0)).max() < 5.0  # N·m per tick: no torque kick


# -- 4. hybrid force/position ------------------------------------------------------------------


def test_hybrid_law_reaches_the_commanded_normal_force() -> None:
    """Eqs. 19-20 engaged on contact (blended in over 0.2 s): 30 N within 5 %."""
    r = run_press_task(
        ArmWorldSpec(), ArmControllerSpec(estimator="fixed", law="hybrid", normal_force_n=30.0)
    )
    f = steady_force(r)
    engaged = int(np.argmax(r.hybrid_weight > 0.0))
    jumps = np.abs(np.diff(r.tau[engaged - 50 : engaged + 300], axis=0)).max()
    print(f"\nhybrid: steady {f:.3f} N for 30 N, peak {r.normal_force_n.max():.1f} N, "
          f"torque step around engagement {jumps:.2f} N·m")  # fmt: skip
    assert r.hybrid_weight[-1] == 1.0
    assert f == pytest.approx(30.0, rel=0.05)
    assert jumps < 5.0


# -- 5. skeleton avoidance ---------------------------------------------------------------------

# Paper's frame = our world: the human's arm is a capsule (radius 5 cm, 0.6 m long) along x at
# y = 1, z = 0.5 m. The iiwa's base stands at (-0.55, 0.80, 0.30) m, unrotated (a pedestal),
# so its home pose puts the tip at (0, 0.80, 0.55), 0.55 m in front of the base. The planned
# path goes straight along +y to (0, 1.30, 0.55): over the human's arm with the tip 5 cm above
# its axis, i.e. through its capsule. The surface and camera are moved out of the way.
AVOID_WORLD = ArmWorldSpec(
    base_position_m=(-0.55, 0.80, 0.30),
    surface=SurfaceSpec(position_m=(0.0, 0.8, 0.0)),
    camera=CameraSpec(position_m=(0.7, 0.35, 0.65), look_at_m=(0.0, 0.8, 0.0)),
)
D_REF = 0.10
AVOID_MARGIN = 0.025


def avoid_run(avoidance: AvoidanceSpec | None) -> ArmTaskResult:
    with ArmWorld(AVOID_WORLD, np.random.default_rng(0)) as w:
        g_wo, g_wt = w.surface_pose(), w.tool_pose().copy()
    start = g_wt[:3, 3]
    plan = line_plan_world(start, start + np.array([0.0, 0.5, 0.0]), 0.1, 0.2, g_wo, g_wt[:3, :3],
                           settle_s=0.2, hold_s=1.5)  # fmt: skip
    spec = ArmControllerSpec(estimator="fixed", avoidance=avoidance)
    return run_arm_task(AVOID_WORLD, spec, plan, human=ScriptedHuman())


def test_skeleton_avoidance_keeps_the_distance_and_the_plain_path_collides() -> None:
    """K = 5 1/s, d_ref = 0.1 m, path at 0.1 m/s: min distance >= d_ref - 2.5 cm with
    avoidance, < 0 without. (The paper's K = 0.5 1/s suits a 10x slower path: the depth
    reached inside the sphere scales as speed / K.)"""
    plain = avoid_run(None)
    avoided = avoid_run(AvoidanceSpec(d_ref_m=D_REF, gain_per_s=5.0))
    d_plain, d_avoid = plain.min_human_distance_m.min(), avoided.min_human_distance_m.min()
    goal = plain.planned_p[-1]
    end_error = float(np.linalg.norm(avoided.tool_p[-1] - goal))
    jumps = {k: np.abs(np.diff(r.tau, axis=0)).max() for k, r in (("plain", plain),
             ("avoided", avoided))}  # fmt: skip
    stats = avoided.timing_stats()["controller_step_us"]
    print(f"\navoidance: min distance {d_avoid * 100:.1f} cm with (d_ref {D_REF * 100:.0f} cm), "
          f"{d_plain * 100:.1f} cm without; end {end_error * 1e3:.1f} mm from the goal; max "
          f"torque step {jumps['avoided']:.2f} N·m (plain {jumps['plain']:.2f}); controller "
          f"step median {stats['median']:.0f} µs")  # fmt: skip
    assert d_plain < 0.0
    assert d_avoid >= D_REF - AVOID_MARGIN
    assert avoided.avoidance_active.any() and not plain.avoidance_active.any()
    assert end_error < 0.01  # the path returns to the plan past the human
    assert jumps["avoided"] < 1.5 * jumps["plain"] + 0.2


# -- timing --------------------------------------------------------------------------------------


def test_report_the_per_tick_cost(miscalibrated: dict[str, ArmTaskResult]) -> None:
    """Cost of ArmController.step + ArmWorld.step at 1 kHz and of the EKF update (reported,
    not asserted beyond sanity: timing depends on the machine)."""
    stats = miscalibrated["fused"].timing_stats()
    print("\ntiming (µs): " + ", ".join(
        f"{k} median {v['median']:.0f} p99 {v['p99']:.0f}" for k, v in stats.items()
    ))  # fmt: skip
    assert stats["ekf_update_us"]["n"] == math.ceil(26.0 * miscalibrated["fused"].t[-1])
    assert stats["tick_us"]["median"] < 5000.0
