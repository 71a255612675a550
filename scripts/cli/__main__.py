"""``python -m scripts.cli``: the ``rhsim`` command."""

import sys

from scripts.cli.app import main

sys.exit(main())
