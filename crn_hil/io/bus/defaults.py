"""The distributed run's default timeouts, in a module of their own: the role commands'
options show them without importing the bus roles (NumPy, Zenoh and the actors)."""

DEFAULT_FRAME_TIMEOUT_S = 10.0
DEFAULT_STARTUP_TIMEOUT_S = 60.0
DEFAULT_DRAIN_TIMEOUT_S = 60.0
