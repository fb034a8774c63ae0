"""Zenoh transport: the key scheme, message schemas and the session wrapper (Bus)."""
