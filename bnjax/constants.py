"""Physical constants of the foot-bot and its proximity sensor (MODEL.md).

Units: metres, seconds, radians. Every number here comes from MODEL.md, which took it
from the ARGoS 3 source (`footbot_proximity`, `dynamics2d`) or the authors' released
arena and controller files.
"""

from __future__ import annotations

import dataclasses
import math


@dataclasses.dataclass(frozen=True)
class FootBot:
    """Static robot and sensor constants. Hashable, so it can be a jit static argument.

    Attributes:
      radius: body radius (m).
      axle: distance between the wheels (m); left wheel on the robot's +y side.
      wheel_speed: speed of a wheel that is ON (m/s); `VMAX = 5` cm/s in the controller.
      dt: control period (s), 10 ticks per second.
      substeps: physics substeps per tick (ARGoS dynamics2d), each dt / substeps long.
      friction: tangential speed lost per unit of normal speed removed in a contact.
      num_sensors: proximity sensors, sensor s at angle pi/24 + s*pi/12 from the heading.
      ray_length: sensor range from the body surface (m).
      near_distance: below this hit distance the reading is 1.
      reading_a, reading_b: reading = a / (d + b) for near_distance <= d <= ray_length.
      threshold: binarisation threshold theta (bit = reading > theta, direct encoding).
    """

    radius: float = 0.085036758
    axle: float = 0.14
    wheel_speed: float = 0.05
    dt: float = 0.1
    substeps: int = 10
    friction: float = 0.07
    num_sensors: int = 24
    ray_length: float = 0.1
    near_distance: float = 0.009889556
    reading_a: float = 0.0100527
    reading_b: float = 0.000163144
    threshold: float = 0.1

    def sensor_angles(self) -> list[float]:
        """Angles (rad) of the sensors relative to the heading, sensor 0 first."""
        return [math.pi / 24 + s * math.pi / 12 for s in range(self.num_sensors)]


FOOTBOT = FootBot()


def footbot_at(wheel_speed: float) -> FootBot:
    """The foot-bot with an ON wheel's speed `wheel_speed` (m/s): `FOOTBOT` itself at its
    own speed (so default runs share one static object and one compile), else a copy."""
    return FOOTBOT if wheel_speed == FOOTBOT.wheel_speed else dataclasses.replace(FOOTBOT, wheel_speed=wheel_speed)

#: Number of inputs per Boolean-network node used throughout the paper.
K_INPUTS = 3

#: How far (m) a given pose may overlap an obstacle: a robot pushed against a wall sits a
#: fraction of a millimetre inside it (the velocity rule stops it after a substep's
#: motion), and a trial starts where the last one left the robot; more means it was put
#: inside. `robot.check_pose` and the ARGoS exporter both use it.
CONTACT_SLACK = 1e-3
