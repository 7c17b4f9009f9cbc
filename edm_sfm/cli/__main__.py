"""``python -m edm_sfm.cli``: the ``edm-sfm`` command."""

import sys

from . import main

sys.exit(main())
