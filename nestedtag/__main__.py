"""``python -m nestedtag`` is the same as the ``nestedtag`` console script."""

import sys

from .cli import main

sys.exit(main())
