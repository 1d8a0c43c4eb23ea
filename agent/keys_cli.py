"""``swarmd keys``: the operator keys that sign missions and commands (docs/security.md).

    swarmd keys operator --name alice --dir /etc/swarmd/operators   # alice.key (0600) and alice.pub

The private key stays with the operator (``swarmd mission --key``, ``swarmd command --key``); every drone
lists the public key under ``[security] operator_keys``.
"""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str]) -> int:
    from transport.signing import SigningKeyError, write_operator_key

    p = argparse.ArgumentParser(prog="swarmd keys", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="what", required=True)
    op = sub.add_parser("operator", help="a new operator key pair")
    op.add_argument("--name", required=True, help="the operator's name, carried in every record it signs")
    op.add_argument("--dir", default=".", help="where to write NAME.key and NAME.pub")
    op.add_argument("--force", action="store_true", help="replace existing files")
    a = p.parse_args(argv)
    try:
        priv, pub = write_operator_key(a.dir, a.name, force=a.force)
    except (SigningKeyError, OSError) as e:
        print(f"swarmd keys: {e}", file=sys.stderr)
        return 2
    print(f"swarmd keys: wrote {priv} (private, 0600: keep it with the operator) and {pub} (list it under "
          f"[security] operator_keys on every drone)")
    return 0
