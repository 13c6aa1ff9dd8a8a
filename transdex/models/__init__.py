"""TransDex networks, one file each (nanoGPT style): config dataclass first, parts, then the whole."""
