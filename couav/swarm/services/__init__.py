"""Cooperation services (the paper's "Cooperation services"): pure logic, then a loop over a Fleet.

- :mod:`.collision`: closest point of approach per pair; one UAV, by a fixed priority, yields.
- :mod:`.connectivity`: the link graph from positions, range and measured link quality;
  look-ahead along the planned legs; hold the UAVs that would break the graph.
- :mod:`.divergence`: actual against planned; re-issue the target, or ask the planner.

Each module's functions take plain arrays and dataclasses (:mod:`.state`) and return
decisions; :mod:`.runner` feeds them from a :class:`couav.Fleet` and carries the decisions out.
"""
