"""Sub-commands of `ecu`: each module has ``register(subparsers)``."""
