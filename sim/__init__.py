"""The simulated world: MAVLink vehicles built on the flight model in couav.energy."""
