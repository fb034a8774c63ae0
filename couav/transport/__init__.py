"""Zenoh transport: the key scheme (:mod:`.keys`), the table of ranges (:mod:`.fields`), the
actions (:mod:`.actions`), message schemas (:mod:`.schemas`) and their codec (:mod:`.codec`),
the bus configuration (:mod:`.config`) and the deployment file that fills it (:mod:`.deployment`),
and the session wrapper (:class:`Bus`).

Nothing else in couav imports ``zenoh`` or spells a key by hand.
"""

from couav.transport import actions, codec, fields, keys, schemas  # noqa: F401
from couav.transport.bus import Bus, Handle, QueryReply, Stream  # noqa: F401
from couav.transport.config import (  # noqa: F401
    BusConfig,
    TlsConfig,
    free_port,
    loopback,
    rendezvous_endpoint,
)
from couav.transport.deployment import bus_config_from_dict, bus_config_from_file  # noqa: F401
