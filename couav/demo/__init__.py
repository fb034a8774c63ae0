"""``couav demo``: the paper's emergency search, planned, flown and watched, on one machine."""
