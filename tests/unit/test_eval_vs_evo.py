"""odos eval against evo itself (GPL: used here, in the tests, only; never by the package)."""

import numpy as np
import pytest
from conftest import MRCLAM, odos_cli

from odos.odometry import LocalisationParameters, replay
from odos.trajectory import Trajectory, evaluate, interpolate_pose, read_pose_log, read_wheel_log

evo_metrics = pytest.importorskip("evo.core.metrics", reason="evo is not installed")
from evo.core.trajectory import PoseTrajectory3D  # noqa: E402


def to_evo(log: Trajectory) -> PoseTrajectory3D:
    xyz = np.column_stack([log.x, log.y, np.zeros_like(log.x)])
    wxyz = np.column_stack(
        [np.cos(log.theta / 2), np.zeros_like(log.x), np.zeros_like(log.x), np.sin(log.theta / 2)]
    )
    return PoseTrajectory3D(positions_xyz=xyz, orientations_quat_wxyz=wxyz, timestamps=log.t)


def evo_numbers(est: Trajectory, gt: Trajectory) -> tuple[float, float]:
    """evo's APE (translation, origin aligned) and RPE (translation, delta 1 m, pairs from the
    reference: `evo_rpe --pairs_from_reference`) RMSE, with
    the ground truth given at the estimate's stamps (so both associate the same samples)."""
    ref = to_evo(interpolate_pose(gt, est.t))
    e = to_evo(est)
    e.align_origin(ref)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((ref, e))
    rpe = evo_metrics.RPE(
        evo_metrics.PoseRelation.translation_part,
        delta=1.0,
        delta_unit=evo_metrics.Unit.meters,
        all_pairs=False,
        pairs_from_reference=True,
    )
    rpe.process_data((ref, e))
    return (
        ape.get_statistic(evo_metrics.StatisticsType.rmse),
        rpe.get_statistic(evo_metrics.StatisticsType.rmse),
    )


def random_drive(seed: int, n: int = 3000):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.05
    theta = np.cumsum(rng.normal(0, 0.05, n))
    x = np.cumsum(0.05 * np.cos(theta))
    y = np.cumsum(0.05 * np.sin(theta))
    gt = Trajectory(t, x, y, theta)
    drift = np.cumsum(rng.normal(0, 0.004, n))  # a heading error that random-walks
    est = Trajectory(
        t,
        1.0 + np.cumsum(0.052 * np.cos(theta + drift)),
        -2.0 + np.cumsum(0.052 * np.sin(theta + drift)),
        theta + drift + 0.3,
    )
    return est, gt


def evo_heading_and_stats(est: Trajectory, gt: Trajectory) -> dict:
    """evo's heading APE and RPE (rotation angle, degrees) and its APE statistics."""
    ref = to_evo(interpolate_pose(gt, est.t))
    e = to_evo(est)
    e.align_origin(ref)
    st = evo_metrics.StatisticsType
    ape_t = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape_t.process_data((ref, e))
    ape_r = evo_metrics.APE(evo_metrics.PoseRelation.rotation_angle_deg)
    ape_r.process_data((ref, e))
    rpe_r = evo_metrics.RPE(
        evo_metrics.PoseRelation.rotation_angle_deg,
        delta=1.0,
        delta_unit=evo_metrics.Unit.meters,
        all_pairs=False,
        pairs_from_reference=True,
    )
    rpe_r.process_data((ref, e))
    return {
        "ape_heading_rmse_deg": ape_r.get_statistic(st.rmse),
        "rpe_heading_deg_per_m": rpe_r.get_statistic(st.rmse),
        "ape_mean_m": ape_t.get_statistic(st.mean),
        "ape_median_m": ape_t.get_statistic(st.median),
        "ape_std_m": ape_t.get_statistic(st.std),
    }


@pytest.mark.parametrize("seed", [1, 2])
def test_heading_errors_and_ape_statistics_match_evo(seed):
    est, gt = random_drive(seed)
    m, _, _ = evaluate(est, gt)
    for name, value in evo_heading_and_stats(est, gt).items():
        assert getattr(m, name) == pytest.approx(value, rel=1e-6), name


def test_the_exported_pairs_give_evo_the_same_ape(tmp_path):
    """evo pairs nearest stamps; with the ground truth exported at the estimate's stamps it sees
    odos eval's pairs exactly."""

    from odos.trajectory import write_tum

    est, gt = random_drive(4)
    est = est.select(slice(None, None, 3))  # stamps between the ground truth's
    write_tum(tmp_path / "est.tum", est)
    write_tum(tmp_path / "gt.tum", gt)
    out = odos_cli(
        "eval",
        str(tmp_path / "est.tum"),
        str(tmp_path / "gt.tum"),
        "--export-gt",
        str(tmp_path / "pairs.tum"),
        "--json",
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    import json

    ours = json.loads(out.stdout.split("\npaired ground truth")[0])
    assert "interpolated" in ours["association"]
    paired = read_pose_log(tmp_path / "pairs.tum")
    e = read_pose_log(tmp_path / "est.tum")
    assert np.array_equal(paired.t, e.t)
    ref, ev = to_evo(paired), to_evo(e)
    ev.align_origin(ref)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((ref, ev))
    assert ours["ape_rmse_m"] == pytest.approx(
        ape.get_statistic(evo_metrics.StatisticsType.rmse), rel=1e-6
    )


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_ape_and_rpe_match_evo_on_synthetic_drives(seed):
    est, gt = random_drive(seed)
    m, _, _ = evaluate(est, gt)
    ape, rpe = evo_numbers(est, gt)
    assert m.ape_rmse_m == pytest.approx(ape, rel=1e-9)
    assert m.rpe_per_m == pytest.approx(rpe, rel=1e-9)  # delta = 1 m: error per metre


@pytest.mark.skipif(not MRCLAM.exists(), reason=f"MRCLAM dataset not found at {MRCLAM}")
@pytest.mark.timeout(120)
def test_ape_and_rpe_match_evo_on_mrclam():
    log = read_wheel_log(MRCLAM / "Robot3_Odometry.dat")
    gt = read_pose_log(MRCLAM / "Robot3_Groundtruth.dat")
    start = interpolate_pose(gt, log.t[:1])
    cfg = LocalisationParameters(
        speed_applies_to="next_interval",
        max_gap=2.0,
        initial_x=float(start.x[0]),
        initial_y=float(start.y[0]),
        initial_yaw=float(start.theta[0]),
    )
    traj = replay(log, cfg, engine="batch")
    est = traj.select((traj.t >= gt.t.min()) & (traj.t <= gt.t.max()))
    m, _, _ = evaluate(est, gt)
    ape, rpe = evo_numbers(est, gt)
    assert m.ape_rmse_m == pytest.approx(ape, rel=1e-9)
    assert m.rpe_per_m == pytest.approx(rpe, rel=1e-9)
