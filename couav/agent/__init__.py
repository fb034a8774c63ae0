"""The UAV agent: autopilot interface, command queue, exception monitor, recorder."""
