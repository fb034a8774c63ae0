"""couav's predictive flight model: vehicle types, dynamics with a position controller, rotor power,
battery.

The simulator (``sim/``) builds its world on this model; planning and the energy models use it
directly. ``couav.energy.model.fly.fly`` flies missions of a whole fleet fast. See
docs/simulator.md for every parameter and equation.
"""

from couav.energy.model.battery import current_for_power, ocv_of
from couav.energy.model.fleet import FleetModel
from couav.energy.model.motion import MOTION_FIELDS, MotionProfile
from couav.energy.model.multirotor import Multirotor
from couav.energy.model.navigator import FleetNavigator, NavEvent, Navigator, Phase, WaypointMission
from couav.energy.model.power import (
    G,
    PowerTerms,
    air_density,
    hover_power_w,
    power_scalar,
    power_terms,
    power_w,
)
from couav.energy.model.vehicle import (
    BatteryParams,
    ControllerParams,
    LimitParams,
    NavParams,
    RotorParams,
    VehicleType,
    list_vehicle_types,
    load_vehicle_type,
    vehicle_type_from_dict,
)

__all__ = [
    "FleetModel",
    "Multirotor",
    "FleetNavigator",
    "Navigator",
    "WaypointMission",
    "NavEvent",
    "Phase",
    "G",
    "PowerTerms",
    "air_density",
    "power_terms",
    "power_w",
    "hover_power_w",
    "power_scalar",
    "current_for_power",
    "ocv_of",
    "VehicleType",
    "RotorParams",
    "BatteryParams",
    "LimitParams",
    "ControllerParams",
    "NavParams",
    "MotionProfile",
    "MOTION_FIELDS",
    "load_vehicle_type",
    "list_vehicle_types",
    "vehicle_type_from_dict",
]
