"""``couav mesh``: a field network in a box, for tests, benches and rehearsals.

Each host (the ground station and every UAV) is a network namespace with its own IP stack and
one mesh interface; links are veth pairs that can be rate-capped, cut and healed; hosts that
are not neighbours reach each other by IP forwarding through the hosts between. The mesh runs
``ip`` and ``tc`` as subprocesses and needs root. It is a tool around couav, not part of an
agent: nothing in couav imports it but the CLI and the demo.
"""

from couav.mesh.mesh import Mesh, deployment_toml
from couav.mesh.net import MeshError
from couav.mesh.topology import GS, Topology, address

__all__ = ["GS", "Mesh", "MeshError", "Topology", "address", "deployment_toml"]
