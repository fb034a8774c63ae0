"""The agent's safety services: each agent protects its own UAV from its peers' statuses.

Every command an agent flies, whoever sent it (a task, ``couav cmd``, the monitor, an
application), is the UAV's *intent*; before and while it is flown, the services decide from the
UAV's own state and its peers' latest statuses whether it goes on as commanded, is held, flies a
sidestep, or is refused. The contract is :mod:`.base`; the services are :mod:`.collision`,
:mod:`.connectivity`, :mod:`.geofence` and :mod:`.divergence`; :mod:`.guard` runs them at every
status tick and steers the autopilot; :mod:`.config` reads their settings from the deployment
file's ``[services]`` table. Every agent applies the same deterministic rules to the same
statuses, so the fleet agrees without a coordinator.
"""
