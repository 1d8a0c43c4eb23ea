"""The ``swarmd`` command: a dispatcher over the ``swarmd.commands`` entry points.

Each package registers its own subcommands in pyproject.toml; a subcommand's module is
imported only when that subcommand runs, so ``swarmd`` itself never imports sim/ or
learn/. An entry point names a ``main(argv) -> int`` function.
"""

from __future__ import annotations

import sys
from importlib.metadata import entry_points

GROUP = "swarmd.commands"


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
    return int(ep.load()(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
