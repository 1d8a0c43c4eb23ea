"""The ``swarmd`` command: a dispatcher over the ``swarmd.commands`` entry points.

Each package registers its own subcommands in pyproject.toml; a subcommand's module is
imported only when that subcommand runs, so ``swarmd`` itself never imports sim/ or
learn/. An entry point names a ``main(argv) -> int`` function.
"""

from __future__ import annotations

import os
import sys
from importlib.metadata import entry_points

GROUP = "swarmd.commands"
# third-party modules that come with an optional extra (pyproject.toml): a command that needs one says how to
# install it instead of raising ModuleNotFoundError
EXTRAS = {"torch": "train", "onnx": "train", "onnxscript": "train", "hypothesis": "dev", "mavsdk": "dev"}


def _commands() -> dict:
    return {ep.name: ep for ep in entry_points(group=GROUP)}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    cmds = _commands()
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: swarmd <command> [options]\n\ncommands:")
        for name in sorted(cmds):
            print(f"  {name}")
        print("\n'swarmd <command> --help' shows a command's options.")
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    ep = cmds.get(name)
    if ep is None:
        print(f"swarmd: unknown command {name!r} (known: {', '.join(sorted(cmds)) or 'none installed'})",
              file=sys.stderr)
        return 2
    try:
        fn = ep.load()
    except ModuleNotFoundError as e:
        extra = EXTRAS.get((e.name or "").split(".")[0])
        if extra is None:
            raise
        print(f"swarmd {name}: needs the '{extra}' extra ({e.name} is not installed): "
              f"pip install 'swarmd[{extra}]' (from a checkout: pip install -e '.[{extra}]')", file=sys.stderr)
        return 2
    try:
        rc = int(fn(rest) or 0)
        sys.stdout.flush()  # here, not at the interpreter's exit, where a closed pipe can no longer be answered
        return rc
    except BrokenPipeError:
        # the reader of stdout went away (`swarmd stress --compare A B | head`): the output is not wanted any more,
        # which is no error. Point stdout at /dev/null so the interpreter's flush at exit does not raise again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141  # 128 + SIGPIPE, what a shell tool reports for the same


if __name__ == "__main__":
    sys.exit(main())
