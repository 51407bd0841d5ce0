"""The gyro's scale and bias from a pose reference: over windows, the reference's heading change
is (integral of gz - bias * T) / scale, linear in 1/scale and bias/scale. An uncalibrated 3 %
scale error ruins a tight filter (the turns then disagree with the wheels); this finds it.
Pure: numpy only."""

from __future__ import annotations

import numpy as np

from ..trajectory import ImuLog, Trajectory, interpolate_pose
from .twist import fit_turn
from .wheels import CalibrationError, Estimate, _windows


def calibrate_gyro(
    imu: ImuLog,
    truth: Trajectory,
    fit_until_s: float,
    window_s: float = 4.0,
    time_offset: float = 0.0,
) -> dict[str, Estimate]:
    """``gyro_scale`` and ``gyro_bias`` (rad/s): the gyro reads gyro_scale * rate + gyro_bias.
    Each sample is the mean rate over the interval that ends at its stamp."""
    t = np.asarray(imu.t, dtype=float) + time_offset
    inside = (t >= truth.t.min()) & (t <= truth.t.max())
    t, gz = t[inside], np.asarray(imu.gz, dtype=float)[inside]
    if len(t) < 10:
        raise CalibrationError("the gyro log and the reference hardly overlap in time")
    end = int(np.searchsorted(t, t[0] + fit_until_s))
    pairs = _windows(t, end, window_s)
    if len(pairs) < 4:
        raise CalibrationError("too few gyro windows in the fitted part; fit over a longer part")
    i, j = np.array(pairs).T
    cg = np.concatenate([[0.0], np.cumsum(gz[1:] * np.diff(t))])
    yaw = np.unwrap(interpolate_pose(truth, t).theta)
    # heading = (integral of gz - bias * T) / scale: linear in 1/scale and -bias/scale
    (inv_scale, minus_bias_over_scale), (s_inv, s_bs) = fit_turn(cg, t, yaw, i, j)
    bias_over_scale = -minus_bias_over_scale
    gyro_scale = 1.0 / inv_scale
    gyro_bias = bias_over_scale * gyro_scale
    scale_std = s_inv / inv_scale**2
    bias_std = float(np.hypot(s_bs * gyro_scale, bias_over_scale * scale_std))
    return {
        "gyro_scale": Estimate(gyro_scale, scale_std),
        "gyro_bias": Estimate(gyro_bias, bias_std),
    }
