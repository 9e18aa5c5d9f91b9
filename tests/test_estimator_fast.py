"""The model filter's cheap arithmetics against filterpy's, and the mount from a TF transform.

``ModelEstimator`` runs filterpy's general predict/update, a hand-written copy of the same
equations at a repeated step, or the steady-state gain (the step's discrete algebraic
Riccati equation, scipy). The reference here is always the filter with ``fast=False``
(filterpy every step) on the same samples; the drives come from the solver.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from halfcar import simulate, synthesize_imu
from halfcar.estimation import Flags, ModelEstimator, ModelFilterConfig, mount_from_transform
from halfcar.estimation.model_filter import BX, DM, KX
from halfcar.roads.profiles import FlatRoad
from halfcar.sim.imu import IMU_NOISE, ImuMount, ImuNoise, ImuSeries

SPEED = 4.57 / 3.6


def _bump_drive(rate=400.0, seconds=12.0, seed=0):
    r = simulate(speed=SPEED, x0=5.0 - 4.0 * SPEED, duration=seconds, rate=1000)
    return synthesize_imu(r, rate, noise=IMU_NOISE, seed=seed)


def _run_pair(imu, **cfg):
    ref = ModelEstimator(config=ModelFilterConfig.for_imu(fast=False, **cfg))
    fast = ModelEstimator(config=ModelFilterConfig.for_imu(**cfg))
    return ref, ref.run(imu), fast, fast.run(imu)


def test_the_hand_written_step_is_filterpys_step():
    imu, truth = _bump_drive()
    ref, a, fast, b = _run_pair(imu, steady_tol=0.0)
    assert ref.update_paths == {"filterpy": len(imu), "fast": 0, "steady": 0}
    # The first sample is filterpy's (nothing to predict); every step after it is fast.
    assert fast.update_paths == {"filterpy": 1, "fast": len(imu) - 1, "steady": 0}
    assert a.flags.tolist() == b.flags.tolist()
    assert np.any(a.flags & Flags.ROAD_FEATURE) and np.any(a.flags & Flags.REAR_ROAD)
    peak = np.abs(truth.pitch_rep103).max()
    assert np.abs(a.pitch - b.pitch).max() <= 1e-9 * peak
    assert np.abs(a.states - b.states).max() <= 1e-9 * np.abs(a.states).max()
    d = np.sqrt(np.einsum("nii->ni", a.covariance))
    rel = np.abs(a.covariance - b.covariance) / (d[:, :, None] * d[:, None, :])
    assert rel.max() <= 1e-8


def test_an_off_grid_step_takes_the_hand_written_step_and_stays_the_same_filter():
    imu, _ = _bump_drive(seconds=6.0)
    keep = np.ones(len(imu), dtype=bool)
    keep[[700, 1500, 1501]] = False  # one dropped sample, then two in a row: on the grid
    t = imu.t.copy()
    t[1000] += 3.37e-4  # one late stamp: the steps before and after it are off the grid
    t[1200] += 0.5e-6  # within 1 us: on the grid
    epoch = 1.7e9  # float seconds of ROS stamps: 0.24 us resolution, still on the grid
    dropped = ImuSeries(t[keep] + epoch, imu.accel[keep], imu.gyro[keep])
    ref, a, fast, b = _run_pair(dropped, steady_tol=0.0)
    # filterpy: the first sample; every other step is fast, the two off-grid steps too (their
    # F, Q from the grid's steps and the series for the remainder).
    assert fast.update_paths["filterpy"] == 1
    assert fast.update_paths["fast"] == len(dropped) - 1
    assert np.abs(a.pitch - b.pitch).max() <= 1e-9 * np.abs(a.pitch).max()


def test_the_steady_state_gain_is_where_the_filter_converges():
    # A long level drive at 10 Hz: the recursion itself converges, slowly (the biases).
    r = simulate(road=FlatRoad(), speed=SPEED, duration=900.0, rate=100)
    noise = ImuNoise(accel_std=0.03, gyro_std=0.003, gyro_bias=(0.0, 0.002, 0.0))
    imu, truth = synthesize_imu(r, 10.0, noise=noise, seed=3)
    cfg = dict(speed=SPEED, gate=10.0)  # no road feature on a level road
    ref = ModelEstimator(config=ModelFilterConfig(fast=False, **cfg))
    ss = ModelEstimator(config=ModelFilterConfig(**cfg))
    a, b = ref.run(imu), ss.run(imu)
    assert ss.update_paths["steady"] > 0.95 * len(imu)
    n = len(imu)
    # The steady covariance is the limit the recursion approaches (still converging
    # after 900 s in the accelerometer-x bias: it falls as the drive goes on; the residual
    # mount pitch, which a level road hardly shows, stays near its prior in both, a few %
    # apart: its 600 s mode is slower still).
    # The accelerometer's x gain (accel_gain_x), which a level road at constant speed does
    # not show either, couples to the pitch (1.3e-3 apart over this drive).
    assert np.abs(b.pitch_var[n // 4:] / a.pitch_var[n // 4:] - 1).max() <= 2e-3
    def rel(i):
        d = np.sqrt(np.diag(a.covariance[i]))
        return np.abs(b.covariance[i] - a.covariance[i]) / np.outer(d, d)

    slow = [BX, DM, KX]
    others = np.delete(np.delete(rel(-1), slow, 0), slow, 1)
    assert others.max() <= 2e-3  # 1.05e-3 with the x gain's slow mode beside them
    assert rel(-1)[BX, BX] < 0.5 * rel(n // 2)[BX, BX]
    assert rel(-1)[DM, DM] <= 0.1
    assert rel(-1)[KX, KX] <= 0.1
    err = np.sqrt(np.mean((a.pitch - truth.pitch_rep103) ** 2))
    assert np.abs(a.pitch - b.pitch)[3 * n // 4:].max() <= 0.03 * err


def test_the_steady_gain_leaves_for_a_feature_or_a_changed_step_and_returns():
    r = simulate(road=FlatRoad(), speed=SPEED, duration=60.0, rate=1000)
    imu, _ = synthesize_imu(r, 400.0, noise=ImuNoise(accel_std=0.01, gyro_std=0.0005),
                            seed=1)
    accel = imu.accel.copy()
    accel[20000, 2] += 1.0  # a knock: the innovation gate fires
    keep = np.ones(len(imu), dtype=bool)
    keep[22000] = False  # a dropped sample
    imu = ImuSeries(imu.t[keep], accel[keep], imu.gyro[keep])
    # Gate 5 sigma: on a level road the gate fires only on the knock (at 3 sigma, about 1 %
    # of 400 Hz samples are false alarms, and each one holds the steady gain off for a while).
    est = ModelEstimator(config=ModelFilterConfig.for_imu(speed=SPEED, gate=5.0))
    ref = ModelEstimator(config=ModelFilterConfig.for_imu(speed=SPEED, gate=5.0, fast=False))
    paths = []
    outs, refs = [], []
    for i in range(len(imu)):
        outs.append(est.update(imu.t[i], imu.accel[i], imu.gyro[i]))
        refs.append(ref.update(imu.t[i], imu.accel[i], imu.gyro[i]))
        paths.append(dict(est.update_paths))
    steady = np.array([p["steady"] for p in paths])
    took = np.diff(np.array([[p[k] for k in ("filterpy", "fast", "steady")] for p in paths]),
                   axis=0).argmax(axis=1)  # 0 filterpy, 1 fast, 2 steady, per sample
    took = np.concatenate([[0], took])
    assert took[19000:20000].tolist() == [2] * 1000  # steady before the knock
    assert outs[20000].flags & Flags.ROAD_FEATURE and took[20000] == 1
    assert took[22000] == 1 and took[22001] == 1  # a dropped sample: the full update...
    assert took[-1000:].tolist() == [2] * 1000  # ...and steady again
    assert steady[-1] > 0.5 * len(imu)
    # Against filterpy's every step: within half the filter's own standard deviation. Not
    # closer at 400 Hz after 1 min: the recursion's bias variances are minutes from the
    # limit the steady gain uses (the 10 Hz test above shows the two meeting).
    pa, pb = np.array([e.pitch for e in refs]), np.array([e.pitch for e in outs])
    sd = np.sqrt([e.pitch_var for e in refs])
    assert np.max(np.abs(pa - pb)[5000:] / sd[5000:]) <= 0.5


class _Msg:
    """A geometry_msgs/TransformStamped look-alike (attributes), as tf2 returns it."""

    def __init__(self, parent, child, xyz, quat):
        ns = type("NS", (), {})
        self.header = ns()
        self.header.frame_id = parent
        self.child_frame_id = child
        self.transform = ns()
        self.transform.translation = ns()
        self.transform.rotation = ns()
        for k, v in zip("xyz", xyz, strict=True):
            setattr(self.transform.translation, k, v)
        for k, v in zip("xyzw", quat, strict=True):
            setattr(self.transform.rotation, k, v)


def test_mount_from_a_transform_is_the_imus_mount():
    rpy = (0.3, -0.2, 1.1)
    q = Rotation.from_euler("xyz", rpy).as_quat()  # x, y, z, w
    msg = _Msg("base_link", "imu_link", (0.8, -0.1, 0.3), q.astype(np.float32))
    mount = mount_from_transform(msg, child="imu_link")
    assert isinstance(mount, ImuMount)
    assert mount.position == pytest.approx((0.8, -0.1, 0.3), abs=1e-7)
    # The transform maps IMU-frame vectors into base_link: R_vehicle_imu, as ImuMount.rpy.
    v = np.array([0.2, -0.5, 9.7])
    assert mount.rotation.apply(v) == pytest.approx(Rotation.from_quat(q).apply(v), abs=1e-6)
    assert mount.rpy == pytest.approx(rpy, abs=1e-6)
    # The synthesiser with that mount and the estimator with the transform agree: a level
    # car at rest reads pitch 0 through the mount.
    r = simulate(road=FlatRoad(), duration=3.0, rate=200)
    imu, _ = synthesize_imu(r, 100.0, mount=ImuMount(position=(0.8, -0.1, 0.3), rpy=rpy))
    out = ModelEstimator(mount=mount, config=ModelFilterConfig.for_imu()).run(imu)
    assert np.abs(out.pitch).max() < 1e-4
    # A dict works too (e.g. a YAML of the transform), without a header.
    d = {"translation": {"x": 1.0, "y": 0.0, "z": 0.0},
         "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
    assert mount_from_transform(d).position == (1.0, 0.0, 0.0)


@pytest.mark.parametrize("msg, match", [
    (_Msg("map", "imu_link", (0, 0, 0), (0, 0, 0, 1)), "header.frame_id is 'map'"),
    (_Msg("base_link", "camera", (0, 0, 0), (0, 0, 0, 1)), "child_frame_id is 'camera'"),
    (_Msg("base_link", "imu_link", (0, 0, 0), (0, 0, 0, 0.5)), "unit quaternion"),
    (_Msg("base_link", "imu_link", (np.nan, 0, 0), (0, 0, 0, 1)), "translation must be finite"),
    ({"translation": {"x": 0, "y": 0}, "rotation": {}}, "translation.z is missing"),
])
def test_mount_from_a_bad_transform_names_the_field(msg, match):
    with pytest.raises(ValueError, match=match):
        mount_from_transform(msg, child="imu_link")


def test_a_tf_mount_gives_the_node_pipeline_the_rotation_and_the_lever_arm():
    from halfcar_estimator.pipeline import EstimatorPipeline

    mount = ImuMount(position=(0.8, 0.0, 0.3), rpy=(0.05, -0.1, 0.0))
    r = simulate(speed=SPEED, x0=5.0 - 2.0 * SPEED, duration=5.0, rate=1000)
    imu, _ = synthesize_imu(r, 100.0, noise=IMU_NOISE, seed=4, mount=mount)
    pipe = EstimatorPipeline({"filter": "model", "speed": SPEED})
    pipe.set_tf_mount(mount)
    assert np.allclose(pipe.estimator.position, mount.position)
    assert np.allclose(pipe.estimator.mount_matrix, mount.rotation.as_matrix())
    ref = ModelEstimator(pipe.cfg.vehicle, pipe.cfg.model, mount=mount)
    got = [pipe.process(imu.t[i], imu.accel[i], imu.gyro[i])[0].estimate.pitch
           for i in range(len(imu))]
    want = [ref.update(imu.t[i], imu.accel[i], imu.gyro[i]).pitch for i in range(len(imu))]
    assert got == want
