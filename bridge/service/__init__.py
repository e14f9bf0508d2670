"""The running bridge: the service (devices → MCL → Zenoh), its supervision, the process shell, ``sim``."""
