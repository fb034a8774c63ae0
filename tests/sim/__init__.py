"""Simulator tests: physics and offline mode, MAVLink vehicles against real MAVSDK."""
