"""Robot models and what a new robot declares: its parts (`Coordinate`, `Part`, `Actuator`),
derived from `AbstractRobot`, and the registry of robot kinds that sweep files name
(`ROBOTS`: kind -> preset function). docs/robots.md walks through adding a robot."""

from ._model.robots import ROBOTS as ROBOTS
from ._model.robots import AbstractRobot as AbstractRobot
from ._model.robots import ThreeWheelRobot as ThreeWheelRobot
from ._model.robots import TwoWheelRobot as TwoWheelRobot
from ._model.robots import pioneer_2dx as pioneer_2dx
from ._model.robots import robocar_c80 as robocar_c80
from ._model.robots import robot_preset as robot_preset
from ._model.robots.base import AXLE_SHARES as AXLE_SHARES
from ._model.robots.base import Actuator as Actuator
from ._model.robots.base import Coordinate as Coordinate
from ._model.robots.base import Part as Part
from ._model.robots.base import body_axes_acceleration as body_axes_acceleration
from ._model.robots.base import e as e
from ._model.robots.base import make_preset as make_preset
from ._model.robots.base import n as n

__all__ = [
    "AXLE_SHARES",
    "AbstractRobot",
    "Actuator",
    "Coordinate",
    "Part",
    "ROBOTS",
    "ThreeWheelRobot",
    "TwoWheelRobot",
    "body_axes_acceleration",
    "e",
    "make_preset",
    "n",
    "pioneer_2dx",
    "robocar_c80",
    "robot_preset",
]
