"""The ``rhsim`` command: ``solve`` problem files, ``run`` driving scenarios, ``plot`` runs
offline, ``sweep`` many episodes, ``audit`` a recorded run's certificates, ``list`` what is
known, draw the ``games`` graph D. One module per subcommand (``register(sub)`` adds its
parser, ``cmd_*`` runs it); :mod:`scripts.cli.app` builds the parser and maps errors to exit
statuses.

Exit status: 0 on success (whatever the verdict), 2 on bad input (a one-line message on
stderr, checked before any work starts) or no command at all (the usage on stderr), 1 on an
internal error, a reader that closed the pipe (``rhsim run --json | head``: nothing on
stderr) or, for ``sweep``, when episodes failed (their rows are kept).
"""

from scripts.checks import UsageError
from scripts.cli.app import build_parser, main

__all__ = ["UsageError", "build_parser", "main"]
