"""MAVLink vehicles that MAVSDK flies like PX4: protocol, modes, parameters, missions."""
