"""The simulated Puzzlebot's parameters, declared once (the TOML section ``encoder_bridge``
extends them with the bridge's own keys)."""

from __future__ import annotations

from typing import Annotated, Literal

from ..odometry.parameters import Section, described


class SimulationParameters(Section):
    rate_hz: Annotated[float, described("simulator wheel loop rate, Hz", gt=0.0, le=10000.0)] = (
        100.0
    )
    path: Annotated[
        Literal["square", "circle", "umbmark", "none"],
        described(
            "path driven while no cmd_vel arrives; umbmark: the bidirectional square of "
            "odos calibrate umbmark (ccw, a 5 s pause, cw), square_side its side"
        ),
    ] = "square"
    square_side: Annotated[float, described("side of the square path, m", gt=0.0)] = 1.0
    # bounded: at 1e9 m/s the square's sides last a nanosecond and the robot only turns
    linear_speed: Annotated[
        float, described("speed on the built-in path, m/s (at most 10)", gt=0.0, le=10.0)
    ] = 0.2
    angular_speed: Annotated[
        float, described("turn rate on the built-in path, rad/s (at most 20)", gt=0.0, le=20.0)
    ] = 0.5
    noise_kr: Annotated[float, described("simulated right wheel noise, rad^2/rad", ge=0.0)] = 1e-4
    noise_kl: Annotated[float, described("simulated left wheel noise, rad^2/rad", ge=0.0)] = 1e-4
    seed: Annotated[int, described("random seed of the simulated noise")] = 1
    right_radius_error: Annotated[
        float,
        described("true right radius = nominal * (1 + this): a systematic error", gt=-0.5, lt=0.5),
    ] = 0.0
    left_radius_error: Annotated[float, described("as right_radius_error", gt=-0.5, lt=0.5)] = 0.0
    separation_error: Annotated[
        float, described("true separation = nominal * (1 + this)", gt=-0.5, lt=0.5)
    ] = 0.0
    imu_rate_hz: Annotated[
        float, described("simulated gyro rate on {ns}/imu, Hz; 0: no IMU", ge=0.0, le=2000.0)
    ] = 100.0
    gyro_bias: Annotated[
        float,
        described("simulated gyro's constant bias, rad/s (0.0087 = 0.5 deg/s, a cheap MEMS gyro)"),
    ] = 0.0087
    gyro_bias_random_walk: Annotated[
        float, described("simulated bias random walk, rad/s/sqrt(s)", ge=0.0)
    ] = 2e-5
    gyro_noise_density: Annotated[
        float, described("simulated gyro white noise, rad/s/sqrt(Hz)", ge=0.0)
    ] = 2e-4
    gyro_scale_error: Annotated[
        float, described("the simulated gyro reads (1 + this) times the true rate", gt=-0.5, lt=0.5)
    ] = 0.0
    gyro_bias_step: Annotated[
        float,
        described(
            "the simulated gyro's bias jumps by this at gyro_bias_step_time, rad/s (a MEMS gyro "
            "knocked or warmed: what localisation's bias-jump detector must catch)",
            ge=-5.0,
            le=5.0,
        ),
    ] = 0.0
    gyro_bias_step_time: Annotated[
        float, described("when the gyro's bias jumps, s after the simulated drive starts", ge=0.0)
    ] = 0.0
    gyro_clock_offset: Annotated[
        float,
        described(
            "the simulated gyro's stamps run this far ahead of the wheels', s (a gyro on "
            "another clock: localisation must refuse it beyond localisation.clock_tolerance)",
            ge=-100.0,
            le=100.0,
        ),
    ] = 0.0
    imu_latency: Annotated[
        float,
        described(
            "the simulated IMU's messages arrive this long after their stamp, s", ge=0.0, le=1.0
        ),
    ] = 0.0
    slip_rate: Annotated[
        float,
        described(
            "simulated wheel slip events per second (a wheel turns, the ground does not follow)",
            ge=0.0,
        ),
    ] = 0.0
    slip_duration: Annotated[float, described("length of a slip event, s", gt=0.0)] = 0.3
    slip_fraction: Annotated[
        float,
        described(
            "share of the slipping wheel's rotation that does not move the robot", ge=0.0, le=1.0
        ),
    ] = 0.5
    wheel_clock_offset: Annotated[
        float,
        described(
            "the wheel stamps run this far behind the true time (the ground truth's clock), s: "
            "a clock offset for odos calibrate to find (it writes it as localisation.time_offset)",
            ge=-1.0,
            le=1.0,
        ),
    ] = 0.0
    # within 2^53: ticks beyond it are no longer exact as a float angle (and did not fit the
    # bridge's info reply: a traceback, no answer to odos nodes)
    initial_ticks_right: Annotated[
        int, described("tick counter at start (a restarted robot)", ge=-(2**53), le=2**53)
    ] = 0
    initial_ticks_left: Annotated[
        int, described("tick counter at start", ge=-(2**53), le=2**53)
    ] = 0
