"""RC input like ArduPilot: the (simulated) radio, RC_CHANNELS_OVERRIDE and the PWM → control mapping.

Mapping: ArduPilot's ``RC_Channel::pwm_to_angle_dz_trim`` (libraries/RC_Channel/RC_Channel.cpp): a
PWM inside trim ± dead zone reads 0; beyond it the remaining travel to MIN/MAX maps linearly onto
0…±1. Steering (ch1, RCMAP_ROLL) ±1 → rudder ±30° (positive = starboard); throttle (ch3,
RCMAP_THROTTLE) ±1 → ±100 % (below trim = reverse); RCn_REVERSED flips the sign. ``control_to_pwm``
is the inverse, which the companion uses to command an exact rudder angle or throttle (with the dead
zone of 30 µs that Rover sets, the nominal ``1500 + angle/30°·500`` would give only about 2/3 of
small angles).

Overrides (GCS_Common.cpp ``handle_rc_channels_override``): channels 1-8, 65535 = leave unchanged,
0 = release to the radio; channels 9-16, 0 or 65535 = leave, 65534 = release. Each overridden channel
expires ``RC_OVERRIDE_TIME`` seconds after it was last set (0 disables overrides, −1 never expires).
"""

from __future__ import annotations

from dataclasses import dataclass

NUM_CHANNELS = 16
UINT16_MAX = 65535
RUDDER_MAX_DEG = 30.0
RC_OPTIONS_IGNORE_OVERRIDES = 1 << 1
"""RC_OPTIONS bit 1, "Ignore MAVLink Overrides" (ArduPilot's RC_OPTIONS; rc().ignore_overrides())."""


@dataclass(frozen=True)
class ChannelCal:
    """One RC channel's calibration: RCn_MIN / RCn_TRIM / RCn_MAX / RCn_DZ (µs) and RCn_REVERSED."""

    min_us: int = 1000
    trim_us: int = 1500
    max_us: int = 2000
    dead_zone_us: int = 30
    reversed: bool = False

    @classmethod
    def from_params(cls, params: dict[str, float], channel: int) -> "ChannelCal":
        """From a vehicle's parameters (``RC1_MIN`` …); missing ones keep Rover's defaults."""
        d = cls()
        get = lambda key, default: params.get(f"RC{channel}_{key}", default)  # noqa: E731
        return cls(int(get("MIN", d.min_us)), int(get("TRIM", d.trim_us)), int(get("MAX", d.max_us)),
                   int(get("DZ", d.dead_zone_us)), bool(get("REVERSED", 0)))


def pwm_to_control(pwm_us: float, cal: ChannelCal = ChannelCal()) -> float:
    """PWM (µs) → control in [−1, 1] with the dead zone around trim and the reversal (ArduPilot's mapping)."""
    r_in = min(max(float(pwm_us), cal.min_us), cal.max_us)
    high, low = cal.trim_us + cal.dead_zone_us, cal.trim_us - cal.dead_zone_us
    value = 0.0
    if pwm_us > high and cal.max_us != high:
        value = (r_in - high) / (cal.max_us - high)
    elif pwm_us < low and low != cal.min_us:
        value = (r_in - low) / (low - cal.min_us)
    return -value if cal.reversed else value


def control_to_pwm(control: float, cal: ChannelCal = ChannelCal()) -> int:
    """Control in [−1, 1] → the PWM (µs, integer) that ``pwm_to_control`` reads back closest to it,
    within [RCn_MIN, RCn_MAX] ∩ [1000, 2000]. A companion commands an exact rudder angle with it."""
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
    return int(min(max(round(pwm), max(cal.min_us, 1000)), min(cal.max_us, 2000)))


def rudder_deg_to_pwm(rudder_deg: float, cal: ChannelCal = ChannelCal()) -> int:
    """Rudder angle (deg, + = starboard) → ch1 PWM (µs)."""
    return control_to_pwm(rudder_deg / RUDDER_MAX_DEG, cal)


def pwm_to_rudder_deg(pwm_us: float, cal: ChannelCal = ChannelCal()) -> float:
    """ch1 PWM (µs) → rudder angle (deg, + = starboard)."""
    return pwm_to_control(pwm_us, cal) * RUDDER_MAX_DEG


def throttle_pct_to_pwm(throttle_pct: float, cal: ChannelCal = ChannelCal()) -> int:
    """Throttle (%, −100…100) → ch3 PWM (µs)."""
    return control_to_pwm(throttle_pct / 100.0, cal)


class RcInput:
    """The 16 RC inputs: simulated radio values plus per-channel overrides with their set times (s).

    Without radio frames an override that lapses is not replaced by anything: Rover's channels update only
    on new input (RC_Channels::read_input), so each keeps its last overridden value (``held_us``) until a
    frame of the radio or a new override comes."""

    def __init__(self, radio_us: list[int] | None = None) -> None:
        self.radio_us = list(radio_us) if radio_us is not None else [1500] * NUM_CHANNELS
        self.override_us: list[int] = [0] * NUM_CHANNELS  # 0 = no override
        self.held_us: list[int] = [0] * NUM_CHANNELS  # a lapsed override still read, without radio frames
        self.override_time_s: list[float] = [0.0] * NUM_CHANNELS
        self.last_override_s = -1.0e9
        self.overrides_received = 0

    def apply_override(self, fields: list[int], now_s: float) -> None:
        """Apply the 18 ``chanN_raw`` fields of one RC_CHANNELS_OVERRIDE (missing ones = leave).

        ``last_override_s`` moves only when the frame set a channel and some override is then held: what
        Rover counts as fresh RC input (RC_Channels::read_input needs a new override and a channel that
        reads one), so frames that only leave or release every channel do not keep a radio failsafe away."""
        changed = False
        for i, value in enumerate(fields[:NUM_CHANNELS]):
            value = int(value)
            if i < 8:
                if value == UINT16_MAX:
                    continue
                self._set(i, value, now_s)  # 0 releases
            else:
                if value in (0, UINT16_MAX):
                    continue
                self._set(i, 0 if value == UINT16_MAX - 1 else value, now_s)
            changed = True
        if changed and any(self.override_us):
            self.last_override_s = now_s
        self.overrides_received += 1

    def _set(self, i: int, value: int, now_s: float) -> None:
        self.override_us[i] = value
        self.override_time_s[i] = now_s
        self.held_us[i] = 0  # new input: the channel updates (a release reads the radio's last value)

    def expire(self, now_s: float, override_time_s: float, radio_frames: bool = True) -> list[int]:
        """Drop overrides older than ``override_time_s`` (−1: never); return the channels (0-based) dropped.
        Without ``radio_frames`` a dropped channel holds its last value; with them, the radio's values rule."""
        if radio_frames:
            self.held_us = [0] * NUM_CHANNELS
        if override_time_s < 0:
            return []
        dropped = []
        for i in range(NUM_CHANNELS):
            if self.override_us[i] and now_s - self.override_time_s[i] > override_time_s:
                if not radio_frames:
                    self.held_us[i] = self.override_us[i]
                self.override_us[i] = 0
                dropped.append(i)
        return dropped

    def clear_overrides(self) -> None:
        self.override_us = [0] * NUM_CHANNELS
        self.held_us = [0] * NUM_CHANNELS

    def overridden(self, ch: int) -> bool:
        """True if channel ``ch`` (1-based) currently has an override."""
        return self.override_us[ch - 1] != 0

    def any_override(self) -> bool:
        return any(self.override_us)

    def value_us(self, ch: int, overrides_enabled: bool = True) -> int:
        """Effective PWM of channel ``ch`` (1-based): the override, else a lapsed override held without radio
        frames, else the radio's last value."""
        if overrides_enabled and self.override_us[ch - 1]:
            return self.override_us[ch - 1]
        if overrides_enabled and self.held_us[ch - 1]:
            return self.held_us[ch - 1]
        return self.radio_us[ch - 1]
