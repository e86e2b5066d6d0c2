"""``--help`` layout and option types shared by the companion's commands."""

from __future__ import annotations

import argparse
import math


class DefaultsHelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows an option's default after its help, unless the help already states it or there is none
    to show (None, an empty list, or a flag that is off)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        nothing = action.default is None or action.default is False or action.default == []
        if "(default" in text or nothing or action.required:
            return text
        return super()._get_help_string(action)


def positive_float(text: str) -> float:
    """argparse type: a finite number above 0 (not nan, not inf)."""
    value = float(text)
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a finite number above 0, got {text}")
    return value


def mavlink_id(text: str) -> int:
    """argparse type: a MAVLink system or component id a sender may use, 1 to 255 (0 means broadcast)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number from 1 to 255, got {text!r}") from None
    if not 1 <= value <= 255:
        raise argparse.ArgumentTypeError(f"a MAVLink id lies from 1 to 255 (0 is broadcast), got {text}")
    return value


STALE_RANGE_S = (0.2, 5.0)
"""Stale limits for a boat (s): below two 10 Hz sensor periods one late message trips the failsafe; above
5 s the boat sails blind. The field config holds to both; the command line to the first, since a
sped-up simulator needs longer limits (``companion.controller.stale_limit_s``)."""


def throttle_percent(text: str) -> float:
    """argparse type: a throttle to steer at, above 0 and at most 100 % (0 leaves no steerage way)."""
    value = float(text)
    if not (math.isfinite(value) and 0.0 < value <= 100.0):
        raise argparse.ArgumentTypeError(f"must be above 0 and at most 100 percent (a boat at 0 cannot steer), "
                                         f"got {text}")
    return value


def stale_seconds(text: str) -> float:
    """argparse type: a stale limit of at least ``STALE_RANGE_S[0]`` seconds."""
    value = float(text)
    if not (math.isfinite(value) and value >= STALE_RANGE_S[0]):
        raise argparse.ArgumentTypeError(f"must be at least {STALE_RANGE_S[0]:g} s, two sensor periods (0.5 s is the "
                                         f"tested value), got {text}")
    return value


def baud_rate(text: str) -> int:
    """argparse type: a serial rate the autopilot offers (``companion.link.STANDARD_BAUDS``)."""
    from companion.link import baud_problem

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a baud rate such as 921600, got {text!r}") from None
    problem = baud_problem(value)
    if problem:
        raise argparse.ArgumentTypeError(problem)
    return value
