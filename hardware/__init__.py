"""flipperctl.hardware: the robot side of sim-to-real.

CANopen (CiA 402) drives and a CANopen IMU over python-can, the safety
supervisor, and the control loop that runs a policy exactly as the simulator
does (onboard/ estimators, observation builder, action mapping, ruckig
set-points).  ``virtual`` holds the virtual devices used in tests and
benchmarks.  Never imports the simulator, pybullet or stable-baselines3.

Entry points::

    deploy(config, policy, duration=10.0, can_log="run.blf", telemetry="run.csv")  # what `flipper deploy` runs

    with VirtualRobot(interface="virtual", channel="vcan_x", plant=NumpyPlant(), mode="lockstep") as robot:
        with FlipperController(HardwareConfig().with_bus(channel="vcan_x"), policy) as ctl:  # configure + activate
            report = ctl.run(duration=5.0)            # or ctl.step() per cycle

``Plant`` (virtual/plant.py) is what a physics backend implements for the virtual
devices; ``PerceptionSource`` is where a heightmap comes from; a policy implements
``Policy`` (flipperctl.policies.runtime.interface: obs -> action, ``blind``,
``control_hz``, its heightmap, observation layout and action mapping), and
``flipperctl.policies.runtime.registry.resolve`` turns a name or a path into one.
"""

from .config import BusConfig, HardwareConfig, NodeConfig, SafetyConfig, TimingConfig, UnitsConfig
from .controller import FlipperController, Lifecycle
from .deploy import deploy
from .errors import ArmingError, BringUpError, BusError, HardwareConfigError, HardwareError, LifecycleError
from .perception import FlatPerception, NoPerception, PerceptionSource
from .safety import SafetyEvent, SafetyState, SafetySupervisor
from .virtual import NumpyPlant, Plant, PlantCommand, VirtualRobot

__all__ = [
    "ArmingError", "BringUpError", "BusConfig", "BusError", "FlatPerception", "FlipperController",
    "HardwareConfig", "HardwareConfigError", "HardwareError", "Lifecycle", "LifecycleError", "NoPerception",
    "NodeConfig", "NumpyPlant", "PerceptionSource", "Plant", "PlantCommand", "SafetyConfig", "SafetyEvent",
    "SafetyState", "SafetySupervisor", "TimingConfig", "UnitsConfig", "VirtualRobot", "deploy",
]
