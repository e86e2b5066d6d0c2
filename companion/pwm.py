"""Rudder angle and throttle percentage → RC PWM, the inverse of ArduPilot's stick mapping.

ArduPilot reads steering and throttle with ``RC_Channel::pwm_to_angle_dz_trim``
(libraries/RC_Channel/RC_Channel.cpp): inside TRIM ± DZ the stick reads 0; beyond it the remaining
travel to MIN/MAX maps linearly onto 0…±1. Rover sets a default dead zone of 30 µs on both channels.
The nominal mapping ``1500 + angle/30°·500`` is the special case DZ = 0; with DZ = 30 it would command
only about 2/3 of small angles, so the companion inverts the dead-zone mapping exactly, from the
vehicle's RCn_MIN/TRIM/MAX/DZ/REVERSED parameters. Results are clamped to [RCn_MIN, RCn_MAX] ∩ [1000, 2000].
"""

from __future__ import annotations

from dataclasses import dataclass

RUDDER_MAX_DEG = 30.0
"""Full steering stick = full rudder (the boat's ±30° rudder limit, ``sim.boat.BoatParams``)."""


@dataclass(frozen=True)
class ChannelCal:
    """One RC input channel's calibration (µs), from the RCn_* parameters."""

    min_us: int = 1000
    trim_us: int = 1500
    max_us: int = 2000
    dead_zone_us: int = 30
    reversed: bool = False

    @classmethod
    def from_params(cls, params: dict[str, float], channel: int) -> "ChannelCal":
        d = cls()
        get = lambda key, default: params.get(f"RC{channel}_{key}", default)  # noqa: E731
        return cls(int(get("MIN", d.min_us)), int(get("TRIM", d.trim_us)), int(get("MAX", d.max_us)),
                   int(get("DZ", d.dead_zone_us)), bool(get("REVERSED", 0)))


def control_to_pwm(control: float, cal: ChannelCal = ChannelCal()) -> int:
    """Stick value in [−1, 1] → PWM (µs) that ArduPilot reads back as that value."""
    c = min(max(float(control), -1.0), 1.0)
    if cal.reversed:
        c = -c
    if c > 0:
        high = cal.trim_us + cal.dead_zone_us
        pwm = high + c * (cal.max_us - high)
    elif c < 0:
        low = cal.trim_us - cal.dead_zone_us
        pwm = low + c * (low - cal.min_us)
    else:
        pwm = cal.trim_us
    lo, hi = max(cal.min_us, 1000), min(cal.max_us, 2000)
    return int(min(max(round(pwm), lo), hi))


def rudder_pwm(rudder_deg: float, cal: ChannelCal = ChannelCal()) -> int:
    """Rudder angle (deg, + = starboard) → ch1 PWM (µs)."""
    return control_to_pwm(rudder_deg / RUDDER_MAX_DEG, cal)


def throttle_pwm(throttle_pct: float, cal: ChannelCal = ChannelCal()) -> int:
    """Throttle (%, −100…100; negative = reverse, below trim) → ch3 PWM (µs)."""
    return control_to_pwm(throttle_pct / 100.0, cal)
