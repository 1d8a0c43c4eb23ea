"""``swarmd bench NAME``: dispatches to benchmarks registered in the ``swarmd.bench`` group."""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from importlib.metadata import entry_points
from pathlib import Path

GROUP = "swarmd.bench"


def machine() -> dict:
    model = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": model, "cores": os.cpu_count(), "python": platform.python_version(),
            "platform": platform.platform()}


def write_results(out_dir: str | Path, name: str, results: dict, table_md: str) -> Path:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results = {"benchmark": name, "date": time.strftime("%Y-%m-%d %H:%M:%S"), "machine": machine(), **results}
    (out / f"{name}.json").write_text(json.dumps(results, indent=2) + "\n")
    (out / f"{name}.md").write_text(table_md + "\n")
    return out


def main(argv: list[str]) -> int:
    benches = {ep.name: ep for ep in entry_points(group=GROUP)}
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: swarmd bench <name> [options]\n\nbenchmarks:")
        for name in sorted(benches):
            print(f"  {name}")
        return 0 if argv else 2
    ep = benches.get(argv[0])
    if ep is None:
        print(f"swarmd bench: unknown benchmark {argv[0]!r} (known: {', '.join(sorted(benches))})", file=sys.stderr)
        return 2
    return int(ep.load()(argv[1:]) or 0)
