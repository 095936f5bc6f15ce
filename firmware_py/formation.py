"""The seed-000 polygon's formation graph: moved to ``firmware_py.control.formation``; this
name stays for the host tools and tests that import it."""
from .control.formation import *  # noqa: F401,F403
from .control.formation import ActivationDistance, neighbour_tables  # noqa: F401
