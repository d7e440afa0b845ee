"""Robot models: one module per robot, parameters as array leaves, named presets."""

from .base import AbstractRobot as AbstractRobot
from .three_wheel import ThreeWheelRobot as ThreeWheelRobot
from .three_wheel import robocar_c80 as robocar_c80
from .two_wheel import TwoWheelRobot as TwoWheelRobot
from .two_wheel import pioneer_2dx as pioneer_2dx

ROBOTS = {"three_wheel": robocar_c80, "two_wheel": pioneer_2dx}


def robot_preset(kind: str, **overrides) -> AbstractRobot:
    """The default preset of a robot kind: ``"three_wheel"`` -> `robocar_c80`,
    ``"two_wheel"`` -> `pioneer_2dx`, with parameter ``overrides`` (names of the preset's
    fields; unknown names and values out of range raise ValueError)."""
    try:
        make = ROBOTS[kind]
    except KeyError:
        raise ValueError(f"unknown robot {kind!r}; accepted: {', '.join(sorted(ROBOTS))}") from None
    return make(**overrides)
