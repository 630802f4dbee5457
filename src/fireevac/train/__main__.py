"""``python -m fireevac.train``: same as ``fireevac train``."""

import sys

from fireevac.train.commands import main

sys.exit(main())
