"""The ``sim:`` section: the simulated youBot world (used by every ``sim`` plugin)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal


@dataclass(frozen=True)
class SimConfig:
    """Parameters of the simulated world. Deterministic for a given ``seed``."""

    seed: int = 0
    #: ``shuttle``: back and forth along the lab corridor; ``loop``: round the room; ``none``:
    #: stand still and follow velocity commands only.
    route: Literal["shuttle", "loop", "none"] = "shuttle"
    #: lab floor plan, metres (the thesis's real lab path was about 11 m x 1.5 m).
    room_length_m: float = field(default=13.0, metadata={"gt": 2.0, "max": 100.0})
    room_width_m: float = field(default=3.0, metadata={"gt": 1.0, "max": 50.0})
    room_height_m: float = field(default=2.6, metadata={"gt": 1.0, "max": 10.0})
    path_length_m: float = field(default=11.0, metadata={"gt": 0.5, "max": 100.0})
    path_width_m: float = field(default=1.5, metadata={"min": 0.0, "max": 50.0})
    speed_m_s: float = field(default=0.3, metadata={"gt": 0.0, "max": 2.0})
    yaw_rate_rad_s: float = field(default=0.6, metadata={"gt": 0.0, "max": 5.0})
    #: wheel slip (relative, per wheel) and encoder noise that make odometry drift.
    wheel_slip: float = field(default=0.02, metadata={"min": 0.0, "max": 0.5})
    encoder_noise_ticks: float = field(default=2.0, metadata={"min": 0.0})
    #: the simulated youBot PC's clock against the Jetson's.
    remote_clock_offset_s: float = 0.35
    remote_clock_drift_ppm: float = field(default=20.0, metadata={"min": -500.0, "max": 500.0})
    #: one-way network delay and its jitter for simulated NTP and shim traffic.
    network_delay_ms: float = field(default=0.4, metadata={"min": 0.0, "max": 1000.0})
    network_jitter_ms: float = field(default=0.2, metadata={"min": 0.0, "max": 1000.0})
    #: camera imperfections
    frame_jitter_ms: float = field(default=1.0, metadata={"min": 0.0, "max": 100.0})
    frame_drop_prob: float = field(default=0.0, metadata={"min": 0.0, "max": 0.9})
    exposure_variation: float = field(default=0.08, metadata={"min": 0.0, "max": 1.0})
    sensor_noise: float = field(default=2.0, metadata={"min": 0.0, "max": 50.0})
    #: run in virtual time (as fast as the computer allows) or pace to the wall clock.
    realtime: bool = False

    def validate(self) -> None:
        """The path must fit in the room, with room for the robot and its camera."""
        if self.path_length_m + 1.0 > self.room_length_m:
            raise ValueError(f"path_length_m ({self.path_length_m:g}) must be at least 1 m "
                             f"shorter than room_length_m ({self.room_length_m:g}): the camera "
                             "reaches 0.4 m ahead of the base when it turns at the ends")
        if self.path_width_m + 0.8 > self.room_width_m:
            raise ValueError(f"path_width_m ({self.path_width_m:g}) must be at least 0.8 m "
                             f"narrower than room_width_m ({self.room_width_m:g}): the base is "
                             "0.38 m wide")
