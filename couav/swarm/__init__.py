"""Fleet API, task files, decentralised step synchronisation, cooperation services."""
