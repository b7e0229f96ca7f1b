"""The flight phase of a drone and the reasons a failsafe stops it."""

from __future__ import annotations

import enum


class Phase(enum.Enum):
    """Where a drone is in its flight (one per drone core).

    ``GROUND``: booted, not started.  ``TAKEOFF``: climbing over its take-off point.
    ``FORMING``: flying to / holding its slot target.  ``FOLLOWING``: flying its slot
    target while it moves along the border.  ``HOLDING``: holding a point (operator hold,
    no slot, all neighbours lost).  ``FAILSAFE``: the vehicle holds on its own (position not
    trusted); no setpoints.  ``LANDING`` / ``RETURNING``: the autopilot lands / returns.
    ``LEFT``: announced its departure; flies no more setpoints.
    """

    GROUND = "ground"
    TAKEOFF = "takeoff"
    FORMING = "forming"
    FOLLOWING = "following"
    HOLDING = "holding"
    FAILSAFE = "failsafe"
    LANDING = "landing"
    RETURNING = "returning"
    LEFT = "left"

    @property
    def flies_setpoints(self) -> bool:
        """True in the phases where the formation step commands the vehicle."""
        return self in (Phase.TAKEOFF, Phase.FORMING, Phase.FOLLOWING, Phase.HOLDING)


class Failsafe(enum.Enum):
    """Why a failsafe acted (logged once per onset)."""

    POSITION_STALE = "position_stale"
    POSITION_IMPLAUSIBLE = "position_implausible"
    ISOLATED = "all_neighbours_lost"
    LINK_LOST = "autopilot_link_lost"
    CLOCK_SKEW = "clock_skew"
    FOREIGN_FLEET = "foreign_fleet"
    HEIGHT_DISAGREEMENT = "height_disagreement"  # baro and GNSS heights apart (telemetry)
