"""Classical reactive baselines on the same sensors as the learned policies.

Both policies see only the encoded observation (``sim.observation``, version 1): 13 ray proximities
(1 − range/30 m, 0 = no return), the goal distance fraction and the goal bearing relative to the bow.
They return rudder indices into ``sim.vector_env.RUDDER_ACTIONS_DEG`` for a batch of N boats at once
(numpy, no loop over boats).

- ``PotentialFieldPolicy`` (``apf``): artificial potential field (Khatib 1986) with a rotational
  (vortex) term so that an obstacle dead ahead is passed on one side instead of being a local minimum
  (De Luca & Oriolo 1994).
- ``GapFollowerPolicy`` (``gap``): free-sector selection on a polar histogram in the spirit of the
  Vector Field Histogram (Borenstein & Koren 1991) with VFH+ obstacle enlargement (Ulrich & Borenstein
  1998), like ArduPilot's BendyRuler: steer to the free bearing closest to the goal, keeping the
  chosen side (hysteresis).

Both turn their desired heading (relative to the bow) into a rudder command with the same law
(``HeadingLaw``): proportional to the heading error, minus a turn-rate damping term, saturated to ±30°
and quantised to the nearest of the 13 commands. The damping matters on this hull: the yaw follows the
rudder with a Nomoto time constant of about 2.3 s behind a 0.5 s actuator lag, and the turn keeps
building after the rudder is eased, so a proportional law with a gain high enough to dodge in time
overshoots and weaves. The turn rate is estimated from the change of the observed goal bearing
(corrected for the boat's own motion) blended with a model of the law's own rudder commands, so the
policies use nothing but the observation; their state carries that memory (and, for ``gap``, the
chosen side).

Defaults were tuned briefly on the ``train`` scenario only (coordinate sweeps over 400-1600 seeded
episodes; never on primary/medium/advanced). Success on 1600 ``train`` episodes with them: apf 35 %,
gap 31 %, pure pursuit (apf without repulsion, same law) 28 %; with a proportional law alone
(``turn_rate_gain_s`` = 0, gain 1) apf 14 %, gap 17 %, pure pursuit 16 %. Both are reactive: neither escapes a U-shaped trap or reliably finds the one gap in
a wall, which is most of what they lose on ``train`` and all of ``advanced``.
"""

from __future__ import annotations

import numpy as np

from policies.base import split_observation
from sim.boat import CRUISE_SPEED_MPS, BoatParams
from sim.observation import GOAL_DISTANCE_SCALE_M
from sim.vector_env import DECISION_PERIOD_S, RUDDER_ACTIONS_DEG

HULL_HALF_BEAM_M = 0.5 * BoatParams().beam_m
"""Half the beam of the simulated hull (1.45 m)."""
HULL_HALF_LENGTH_M = 0.5 * BoatParams().length_m
"""Half the length of the simulated hull (4.15 m). The fan measures from the hull's centre, so the bow
is this far ahead of the ranges' origin."""
LASER_RANGE_M = 30.0
"""Range of the laser fan in the shipped scenarios (Yan et al. 2021, §4.1)."""
LASER_SPAN_DEG = 180.0
"""Angular span of the fan: ray i of 13 is at −90° + 15°·i from the bow (positive = starboard)."""


def decode_fan(observation: np.ndarray, max_range_m: float = LASER_RANGE_M,
               span_deg: float = LASER_SPAN_DEG) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Observation (N, R+3) → ranges (N, R) in m (``inf`` = no return), ray bearings (R,) in rad
    relative to the bow, goal distance (N,) in m (saturating at ``GOAL_DISTANCE_SCALE_M``) and goal
    bearing (N,) in rad relative to the bow (positive = starboard)."""
    prox, dist_frac, goal_bearing_rad = split_observation(observation)
    prox = prox.astype(float)
    ranges_m = np.where(prox > 0.0, (1.0 - prox) * max_range_m, np.inf)
    n_rays = prox.shape[1]
    span = np.deg2rad(span_deg)
    bearings_rad = np.linspace(-span / 2, span / 2, n_rays) if n_rays > 1 else np.zeros(1)
    return ranges_m, bearings_rad, dist_frac.astype(float) * GOAL_DISTANCE_SCALE_M, goal_bearing_rad


def hull_extent_m(bearings_rad: np.ndarray, half_length_m: float = HULL_HALF_LENGTH_M,
                  half_beam_m: float = HULL_HALF_BEAM_M) -> np.ndarray:
    """Distance (m) from the hull's centre to its rectangular outline along each bearing (rad)."""
    c, s = np.abs(np.cos(bearings_rad)), np.abs(np.sin(bearings_rad))
    return np.minimum(half_length_m / np.maximum(c, 1e-9), half_beam_m / np.maximum(s, 1e-9))


def rudder_index(rudder_deg: np.ndarray) -> np.ndarray:
    """Rudder angles (deg, (N,)) saturated to the limits and rounded to the nearest command index."""
    rudder_deg = np.clip(rudder_deg, RUDDER_ACTIONS_DEG[0], RUDDER_ACTIONS_DEG[-1])
    step_deg = RUDDER_ACTIONS_DEG[1] - RUDDER_ACTIONS_DEG[0]
    idx = np.rint((rudder_deg - RUDDER_ACTIONS_DEG[0]) / step_deg).astype(int)
    return np.clip(idx, 0, len(RUDDER_ACTIONS_DEG) - 1)


class HeadingLaw:
    """Rudder (deg) = ``heading_gain`` · (ψ_d − ``turn_rate_gain_s`` · r̂), in deg and deg/s, then
    saturated and quantised (``rudder_index``); ``turn_rate_gain_s`` = 0 gives the plain proportional
    law. ψ_d is the desired heading relative to the bow, r̂ the estimated turn rate.

    r̂ (positive = turning to starboard) is a small observer over the law's own memory: a first-order
    Nomoto model (Nomoto et al. 1957; Fossen 2011, §7.1) driven by the rudder the law commanded, through
    a first-order model of the actuator, predicts the turn rate; the rate measured from two consecutive
    goal bearings β (relative to the bow) corrects it with gain ``rate_correction_gain``. The measured
    rate follows from β̇ = U sin β / d − r for a boat moving ahead at U toward a goal d away:
    r = U sin β / d − Δβ/Δt. One measurement alone is noisy (compass noise of 1.5° is 4°/s over 0.5 s);
    the model alone would ignore currents and waves. ``rate_correction_gain`` = 1 uses the measurement
    only. The model defaults fit the simulated Viknes 830 at cruise speed (``sim.boat``: least squares
    over 5 s step responses to 10°, 20° and 30° of rudder; full rudder gives 19°/s after 2 s and
    33°/s at most).

    The memory is three columns per boat: previous goal bearing (rad, NaN before the first decision),
    r̂ (rad/s) and the modelled rudder angle (deg).
    """

    n_state = 3

    def __init__(self, heading_gain: float, turn_rate_gain_s: float, rate_correction_gain: float = 0.3,
                 nomoto_gain_per_s: float = 1.5, nomoto_time_constant_s: float = 2.3,
                 rudder_time_constant_s: float = BoatParams().rudder_time_constant_s,
                 speed_mps: float = CRUISE_SPEED_MPS,
                 period_s: float = DECISION_PERIOD_S) -> None:
        self.heading_gain = heading_gain
        self.turn_rate_gain_s = turn_rate_gain_s
        self.rate_correction_gain = rate_correction_gain
        self.nomoto_gain_per_s = nomoto_gain_per_s
        self.nomoto_time_constant_s = nomoto_time_constant_s
        self.rudder_time_constant_s = rudder_time_constant_s
        self.speed_mps = speed_mps
        self.period_s = period_s

    def initial_state(self, n: int) -> np.ndarray:
        state = np.zeros((n, self.n_state))
        state[:, 0] = np.nan
        return state

    def measured_turn_rate_radps(self, goal_bearing: np.ndarray, previous_bearing: np.ndarray,
                                 goal_m: np.ndarray) -> np.ndarray:
        """Turn rate from two consecutive goal bearings (NaN where there is no previous one)."""
        change = np.angle(np.exp(1j * (goal_bearing - previous_bearing)))  # wrapped to (−π, π]
        own_motion = self.speed_mps * np.sin(goal_bearing) / np.maximum(goal_m, 1.0)
        return own_motion - change / self.period_s

    def rudder(self, desired_rad: np.ndarray, goal_bearing: np.ndarray, goal_m: np.ndarray,
               state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Command indices (N,) and the new memory (N, 3)."""
        previous, rate, rudder_deg = state[:, 0], state[:, 1], state[:, 2]
        measured = self.measured_turn_rate_radps(goal_bearing, previous, goal_m)
        first = ~np.isfinite(measured)
        rate = np.where(first, 0.0, rate + self.rate_correction_gain * np.where(first, 0.0, measured - rate))
        command = rudder_index(self.heading_gain * np.rad2deg(desired_rad - self.turn_rate_gain_s * rate))
        command_deg = RUDDER_ACTIONS_DEG[command]
        # Predict one period ahead with the actuator and Nomoto models (exact discretisation of each lag).
        a_rudder = 1.0 - np.exp(-self.period_s / self.rudder_time_constant_s)
        a_yaw = 1.0 - np.exp(-self.period_s / self.nomoto_time_constant_s)
        rudder_deg = rudder_deg + a_rudder * (command_deg - rudder_deg)
        rate = rate + a_yaw * (np.deg2rad(self.nomoto_gain_per_s * rudder_deg) - rate)
        return command, np.stack([goal_bearing.astype(float), rate, rudder_deg], axis=1)


class PotentialFieldPolicy:
    """Artificial potential field steering (Khatib 1986, "Real-time obstacle avoidance for
    manipulators and mobile robots", IJRR 5(1)), as used for USVs in many reactive planners.

    In the body frame (x forward, y starboard) the goal pulls with a unit force (a conical potential)
    scaled by ``attractive_gain``; each ray's return pushes away from itself with Khatib's FIRAS
    magnitude η (1/ρ − 1/ρ0) / ρ², ρ being the clearance from the hull (range minus the rectangular
    hull's extent along the ray, floored at ``min_clearance_m``) and ρ0 = ``influence_distance_m``.
    Returns beyond ρ0 or beyond the goal push nothing. Pushes are weighted by max(cos θ, 0)^p
    (θ the ray bearing, p = ``bearing_exponent``): a boat at speed cannot back away, and turning away
    from a return abeam only swings the stern into it. A pure field has a local minimum when an obstacle
    lies on the line to the goal (the pushes cancel sideways); as in rotational (vortex) fields (De Luca
    & Oriolo 1994, "Local incremental planning for nonholonomic mobile robots", ICRA) each push gets a
    tangential part ``vortex_ratio`` times as large that slides the boat past the return on the side
    away from it (starboard for a return dead ahead, as COLREGs rules 8 and 14 favour). The direction of
    the total force is the desired heading, followed with ``HeadingLaw``.

    Parameters (defaults tuned on ``train``):
        attractive_gain: magnitude of the goal pull (dimensionless).
        repulsive_gain_m3: Khatib's η (m³, so that the push is dimensionless like the pull).
        influence_distance_m: ρ0, clearance beyond which a return exerts no push (m).
        min_clearance_m: floor on the clearance, bounding the push (m).
        vortex_ratio: tangential / radial part of each push.
        bearing_exponent: p of the forward weighting max(cos θ, 0)^p.
        heading_gain: rudder deg per deg of heading error.
        turn_rate_gain_s: damping, s of turn rate subtracted from the heading error (0: pure P law).
        rate_correction_gain: weight of the measured turn rate in ``HeadingLaw``'s estimate.
        half_beam_m, half_length_m: hull outline (m); max_range_m, span_deg: the fan.
    """

    name = "apf"
    rows_independent = True  # numpy row by row (policies.base)

    def __init__(self, attractive_gain: float = 1.0, repulsive_gain_m3: float = 1.0e4,
                 influence_distance_m: float = 30.0, min_clearance_m: float = 0.5,
                 vortex_ratio: float = 6.0, bearing_exponent: float = 3.0, heading_gain: float = 4.0,
                 turn_rate_gain_s: float = 4.0, rate_correction_gain: float = 0.3,
                 half_beam_m: float = HULL_HALF_BEAM_M, half_length_m: float = HULL_HALF_LENGTH_M, max_range_m: float = LASER_RANGE_M,
                 span_deg: float = LASER_SPAN_DEG) -> None:
        self.attractive_gain = attractive_gain
        self.repulsive_gain_m3 = repulsive_gain_m3
        self.influence_distance_m = influence_distance_m
        self.min_clearance_m = min_clearance_m
        self.vortex_ratio = vortex_ratio
        self.bearing_exponent = bearing_exponent
        self.law = HeadingLaw(heading_gain, turn_rate_gain_s, rate_correction_gain)
        self.half_beam_m = half_beam_m
        self.half_length_m = half_length_m
        self.max_range_m = max_range_m
        self.span_deg = span_deg

    def initial_state(self, n: int) -> np.ndarray:
        """(N, 3): the memory of ``HeadingLaw``."""
        return self.law.initial_state(n)

    def reset_state(self, state: np.ndarray, mask: np.ndarray) -> np.ndarray:
        state = np.array(state, dtype=float, copy=True)
        state[np.asarray(mask, dtype=bool)] = self.law.initial_state(1)[0]
        return state

    def desired_heading(self, ranges_m: np.ndarray, bearings: np.ndarray, goal_m: np.ndarray,
                        goal_bearing: np.ndarray) -> np.ndarray:
        """Direction of the total force (N,), rad relative to the bow (positive = starboard)."""
        rho0 = self.influence_distance_m
        extent = hull_extent_m(bearings, self.half_length_m, self.half_beam_m)
        clearance = np.maximum(ranges_m - extent[None, :], self.min_clearance_m)
        active = (clearance < rho0) & (ranges_m < goal_m[:, None])
        cos_b, sin_b = np.cos(bearings)[None, :], np.sin(bearings)[None, :]
        forward = np.maximum(cos_b, 0.0) ** self.bearing_exponent
        push = np.where(active, self.repulsive_gain_m3 * (1.0 / clearance - 1.0 / rho0) / clearance**2, 0.0)
        push = push * forward
        # Radial part, away from each return: −push·(cos θ, sin θ).
        fx = self.attractive_gain * np.cos(goal_bearing) - (push * cos_b).sum(axis=1)
        fy = self.attractive_gain * np.sin(goal_bearing) - (push * sin_b).sum(axis=1)
        # Tangential part: the radial one turned a quarter turn, side·(−sin θ, cos θ), side = +1 (pass to
        # starboard of it) for returns to port or dead ahead and −1 for returns to starboard.
        side = np.where(bearings > 1e-9, -1.0, 1.0)[None, :]
        fx -= self.vortex_ratio * (push * side * sin_b).sum(axis=1)
        fy += self.vortex_ratio * (push * side * cos_b).sum(axis=1)
        return np.arctan2(fy, fx)

    def act(self, observation: np.ndarray, state: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        obs = np.atleast_2d(observation)
        state = self.initial_state(obs.shape[0]) if state is None else np.asarray(state, dtype=float)
        ranges_m, bearings, goal_m, goal_bearing = decode_fan(obs, self.max_range_m, self.span_deg)
        desired = self.desired_heading(ranges_m, bearings, goal_m, goal_bearing)
        return self.law.rudder(desired, goal_bearing, goal_m, state)


class GapFollowerPolicy:
    """Free-sector (gap) steering on a polar histogram of the fan: Borenstein & Koren 1991, "The vector
    field histogram — fast obstacle avoidance for mobile robots", IEEE T-RA 7(3), with obstacle
    enlargement by the vehicle's size as in VFH+ (Ulrich & Borenstein 1998, ICRA), in the manner of
    ArduPilot's BendyRuler (probe bearings ever farther from the goal bearing, take the first clear one,
    resist changing side).

    Each ray is a histogram sector of half-width ``sector_half_width_deg`` (half the 15° ray spacing by
    default). A return closer than ``safe_distance_m``
    (and closer than the goal) blocks its sector widened on each side by the angle that the hull's
    half-beam plus ``margin_m`` subtends at its range, asin((b + m)/r), capped at ``max_block_deg``
    from the ray (a return abeam does not block the bow's own heading: turning away from it would swing
    the stern into it). Candidate bearings every ``resolution_deg`` across the fan are free where no
    widened sector covers them, and wide where every candidate within ±``min_gap_deg``/2 is free too, so
    the boat aims inside a gap wide enough for the hull at that range rather than at its edge. If the goal
    bearing is free (a goal behind the fan is checked at the fan's edge) the boat steers to the goal;
    otherwise to the wide (else merely free) candidate closest to the goal bearing, a candidate on the
    other side of the goal than last time costing ``side_hysteresis_deg`` more. With nothing free it
    turns hard toward the more open half of the fan. Steering uses ``HeadingLaw``.

    Parameters (defaults tuned on ``train``):
        safe_distance_m: returns closer than this block their sector (m).
        margin_m: clearance kept beyond the hull's half-beam (m).
        min_gap_deg: angular width a gap needs around the chosen bearing (deg).
        resolution_deg: spacing of candidate bearings (deg).
        side_hysteresis_deg: extra cost of switching the avoidance side (deg).
        max_block_deg: cap on a blocked sector's half-width (deg).
        sector_half_width_deg: half-width of a ray's own sector before widening (deg).
        heading_gain: rudder deg per deg of heading error.
        turn_rate_gain_s: damping, s of turn rate subtracted from the heading error (0: pure P law).
        rate_correction_gain: weight of the measured turn rate in ``HeadingLaw``'s estimate.
        half_beam_m: hull half-beam (m); max_range_m, span_deg: the fan.
    """

    name = "gap"
    rows_independent = True  # numpy row by row (policies.base)

    def __init__(self, safe_distance_m: float = 30.0, margin_m: float = 0.5, min_gap_deg: float = 10.0,
                 resolution_deg: float = 2.5, side_hysteresis_deg: float = 20.0, max_block_deg: float = 80.0,
                 sector_half_width_deg: float = 7.5,
                 heading_gain: float = 2.0, turn_rate_gain_s: float = 1.0, rate_correction_gain: float = 0.3,
                 half_beam_m: float = HULL_HALF_BEAM_M, max_range_m: float = LASER_RANGE_M,
                 span_deg: float = LASER_SPAN_DEG) -> None:
        self.safe_distance_m = safe_distance_m
        self.margin_m = margin_m
        self.min_gap_deg = min_gap_deg
        self.resolution_deg = resolution_deg
        self.side_hysteresis_deg = side_hysteresis_deg
        self.max_block_deg = max_block_deg
        self.sector_half_width_deg = sector_half_width_deg
        self.law = HeadingLaw(heading_gain, turn_rate_gain_s, rate_correction_gain)
        self.half_beam_m = half_beam_m
        self.max_range_m = max_range_m
        self.span_deg = span_deg
        half = span_deg / 2
        self.candidates_rad = np.deg2rad(np.arange(-half, half + 1e-9, resolution_deg))

    def initial_state(self, n: int) -> np.ndarray:
        """(N, 4): the memory of ``HeadingLaw`` (columns 0-2) and the avoidance side (column 3:
        −1 port, +1 starboard, 0 none)."""
        return np.concatenate([self.law.initial_state(n), np.zeros((n, 1))], axis=1)

    def reset_state(self, state: np.ndarray, mask: np.ndarray) -> np.ndarray:
        state = np.array(state, dtype=float, copy=True)
        state[np.asarray(mask, dtype=bool)] = self.initial_state(1)[0]
        return state

    def blocked(self, ranges_m: np.ndarray, bearings: np.ndarray, goal_m: np.ndarray,
                directions: np.ndarray) -> np.ndarray:
        """(N, D) bool: direction d (rad relative to the bow; (D,) or (N, D)) lies in a widened sector."""
        sector = np.deg2rad(self.sector_half_width_deg)
        close = (ranges_m < self.safe_distance_m) & (ranges_m < goal_m[:, None])  # (N, R)
        r = np.where(close, ranges_m, np.inf)
        widen = np.arcsin(np.clip((self.half_beam_m + self.margin_m) / np.maximum(r, 1e-6), 0.0, 1.0))
        half_width = np.minimum(sector + widen, np.deg2rad(self.max_block_deg))
        half_width = np.where(close, half_width, -1.0)  # (N, R)
        d = np.broadcast_to(directions, (ranges_m.shape[0], np.shape(directions)[-1]))
        off = np.abs(d[:, :, None] - bearings[None, None, :])  # (N, D, R)
        return (off <= half_width[:, None, :]).any(axis=2)

    def desired_heading(self, ranges_m: np.ndarray, bearings: np.ndarray, goal_m: np.ndarray,
                        goal_bearing: np.ndarray, side: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Desired heading (N,) in rad relative to the bow, and the new side memory (N,) in {−1, 0, 1}."""
        n = ranges_m.shape[0]
        half = np.deg2rad(self.span_deg / 2)
        goal_in_fan = np.clip(goal_bearing, -half, half)
        goal_free = ~self.blocked(ranges_m, bearings, goal_m, goal_in_fan[:, None])[:, 0]

        cand = self.candidates_rad
        free = ~self.blocked(ranges_m, bearings, goal_m, cand)  # (N, D)
        k = int(round(self.min_gap_deg / 2 / self.resolution_deg))
        wide = free.copy()
        for s in range(1, k + 1):  # erosion by ±k candidates (a few shifts, each vectorised over boats)
            wide[:, s:] &= free[:, :-s]
            wide[:, :-s] &= free[:, s:]
            wide[:, :s] = False
            wide[:, -s:] = False
        usable = np.where(wide.any(axis=1, keepdims=True), wide, free)

        diff = cand[None, :] - goal_in_fan[:, None]
        cand_side = np.sign(diff).astype(int)
        switch = (side[:, None] != 0) & (cand_side != 0) & (cand_side != side[:, None])
        cost = np.abs(diff) + np.deg2rad(self.side_hysteresis_deg) * switch + 1e-9 * (cand_side < 0)
        cost = np.where(usable, cost, np.inf)  # the 1e-9 breaks ties to starboard (COLREGs rules 8, 14)
        best = np.argmin(cost, axis=1)
        any_usable = usable.any(axis=1)

        # Nothing free: hard over toward the more open half (larger summed range; starboard on a tie).
        open_r = np.minimum(ranges_m, self.max_range_m)
        starboard_open = (open_r * (bearings > 0)).sum(axis=1) >= (open_r * (bearings < 0)).sum(axis=1)
        trapped = np.where(starboard_open, half, -half)

        heading = np.where(goal_free, goal_bearing, np.where(any_usable, cand[best], trapped))
        new_side = np.where(goal_free, 0, np.where(any_usable, cand_side[np.arange(n), best],
                                                   np.where(starboard_open, 1, -1)))
        return heading, new_side.astype(int)

    def act(self, observation: np.ndarray, state: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        obs = np.atleast_2d(observation)
        state = self.initial_state(obs.shape[0]) if state is None else np.asarray(state, dtype=float)
        ranges_m, bearings, goal_m, goal_bearing = decode_fan(obs, self.max_range_m, self.span_deg)
        heading, side = self.desired_heading(ranges_m, bearings, goal_m, goal_bearing, state[:, 3].astype(int))
        command, law_state = self.law.rudder(heading, goal_bearing, goal_m, state[:, :3])
        return command, np.concatenate([law_state, side[:, None].astype(float)], axis=1)
