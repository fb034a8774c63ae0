"""Zenoh transport: the key scheme (:mod:`.keys`), message schemas (:mod:`.messages`),
configuration (:mod:`.config`) and the session wrapper (:class:`Bus`).

Nothing else in couav imports ``zenoh`` or spells a key by hand.
"""

from couav.transport import keys, messages  # noqa: F401
from couav.transport.bus import Bus, Handle, QueryReply, Stream  # noqa: F401
from couav.transport.config import (  # noqa: F401
    BusConfig,
    TlsConfig,
    bus_config_from_dict,
    bus_config_from_file,
    free_port,
    loopback,
    rendezvous_endpoint,
)
