"""What each calibrated parameter needs from the data: one home for the rules the fits apply and
the text ``odos calibrate --needs`` and its skip lines give. Pure."""

from __future__ import annotations

from .noise import WINDOWS_S
from .timing import MIN_LAG_S, MIN_TURN_RATE, needed_for_offset
from .wheels import MAX_CONDITION, MIN_DISTANCE_M


def requirements(window_s: float = 4.0) -> dict[str, str]:
    """Parameter group -> the minimum duration and motion it needs in the fitted part."""
    heading_s = 2 * window_s
    return {
        "offset": (
            f"at least {needed_for_offset(MIN_LAG_S):.1f} s with turns (yaw rate spread >= "
            f"{MIN_TURN_RATE:g} rad/s) to search +-{MIN_LAG_S:g} s; {needed_for_offset(1.0):.0f} s "
            f"for the full +-1 s"
        ),
        "separation": (
            f"(wheel logs: each radius over the separation, from the heading) at least "
            f"{heading_s:g} s of windows of {window_s:g} s, with spins or arcs both ways and "
            f"straights (the windows' condition number <= {MAX_CONDITION:g})"
        ),
        "scale": (
            f"(wheel logs: the separation itself, from the positions) at least "
            f"{MIN_DISTANCE_M:g} m driven; without it the radii stay relative to the nominal "
            f"separation"
        ),
        "angular": (
            f"(twist logs: w scale and bias) at least {2 * window_s:g} s, turns of different "
            f"rates and standing still or driving straight"
        ),
        "linear": (
            f"(twist logs: v scale and bias) at least {2 * window_s:g} s, driving at different "
            f"speeds"
        ),
        "noise": (
            f"(kr, kl) at least 8 windows of {min(WINDOWS_S):g}-{max(WINDOWS_S):g} s with the "
            f"wheels turning, after the multipliers (minutes for a figure within 10 %)"
        ),
    }
