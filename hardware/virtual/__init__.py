"""Virtual devices: CiA 402 drives and an IMU that speak only CAN, behind a Plant.

``VirtualRobot`` starts them on a python-can channel; ``Plant`` is the interface a
physics backend implements; ``NumpyPlant`` is the default one.
"""

from .drive import VirtualDrive
from .imu import VirtualImu
from .plant import NumpyPlant, NumpyPlantConfig, Plant, PlantCommand
from .robot import VirtualRobot

__all__ = ["NumpyPlant", "NumpyPlantConfig", "Plant", "PlantCommand", "VirtualDrive", "VirtualImu", "VirtualRobot"]
