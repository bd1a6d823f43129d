"""``python -m deploy.cli``: the ``duallane`` command."""

import sys

from deploy.cli import main

sys.exit(main())
