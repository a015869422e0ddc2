"""``python -m mav_ahrs`` = the ``mav-ahrs`` command."""
import sys

from .cli import main

sys.exit(main())
