"""``python -m mav_ahrs`` = the ``mav-ahrs`` command."""
from .cli import entry

entry()
