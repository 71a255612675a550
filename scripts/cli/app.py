"""The ``rhsim`` parser and its error handling: one subparser per subcommand module of
:mod:`scripts.cli`, each adding itself with ``register(sub)``."""

from __future__ import annotations

import argparse
import sys

import synth
from scripts.checks import UsageError
from scripts.cli import audit, check, games, listing, plot, run, solve, sweep

#: The subcommands in the order ``rhsim --help`` lists them.
COMMANDS = (solve, run, plot, sweep, audit, check, listing, games)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rhsim",
        description="Tunable reactive synthesis from STL and receding-horizon driving runs.",
    )
    p.add_argument("--version", action="version", version=f"rhsim {synth.__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for command in COMMANDS:
        command.register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run one ``rhsim`` command; its exit status (:mod:`scripts.cli`). No command is a usage
    error (exit 2, the usage on stderr), as with argparse tools. A reader that stops reading
    (``rhsim run --json | head``) ends the command quietly (exit 1; the Python docs' recipe
    for SIGPIPE, "Note on SIGPIPE" in the signal module)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_usage(sys.stderr)
        print(f"rhsim: error: a command is required: one of "
              f"{', '.join(_names(parser))} (rhsim --help lists them)", file=sys.stderr)
        return 2
    try:
        code = args.func(args)
        sys.stdout.flush()  # a closed pipe shows here, not at interpreter exit
        return code
    except BrokenPipeError:
        _quiet_stdout()
        return 1
    except synth.InternalError as exc:
        print(f"rhsim {args.command}: internal error (please report it): {exc}", file=sys.stderr)
        return 1
    except (synth.SynthError, UsageError, OSError) as exc:
        if getattr(args, "debug", False) and getattr(exc, "traceback_text", ""):
            print(exc.traceback_text, file=sys.stderr, end="")  # user code's, on --debug
        print(f"rhsim {args.command}: error: {one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"rhsim {args.command}: interrupted", file=sys.stderr)
        return 130


def _names(parser: argparse.ArgumentParser) -> list[str]:
    """The subcommands' names, in --help's order."""
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return list(sub.choices)


def _quiet_stdout() -> None:
    """After a broken pipe: point stdout at /dev/null, so the interpreter's last flush of
    what is still buffered does not print "Exception ignored ... BrokenPipeError"."""
    import os

    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # not a real file (a test's capture)
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, fd)
    os.close(devnull)


def one_line(exc: BaseException) -> str:
    """The message of ``exc`` on one line; a spec syntax error marks its caret inline."""
    msg = str(exc)
    syntax = exc if isinstance(exc, synth.SpecSyntaxError) else exc.__cause__
    if isinstance(syntax, synth.SpecSyntaxError):  # the caret needs lines: mark inline
        msg = msg.replace(str(syntax), syntax.inline())
    return " ".join(msg.split())
