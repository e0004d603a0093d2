"""``python -m auvform_mj`` is the ``auvform`` command."""

import sys

from auvform_mj.cli import main

sys.exit(main())
