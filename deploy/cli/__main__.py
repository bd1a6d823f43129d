"""``python -m deploy.cli``: the ``duallane`` command."""

import sys

from deploy.cli import main

if __name__ == "__main__":  # not on a mere import (a walk over the package's modules)
    sys.exit(main())
