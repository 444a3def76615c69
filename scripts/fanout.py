"""Print the largest nets of a synthesis run's netlist (``DIR/top.json`` of ``akcel synth``).

    .venv/bin/python scripts/fanout.py out/synth/top-ecp5-85k [COUNT]

Each row: sinks, the net's name, its driver's cell type and the sinks per cell pin. The
clock and the reset lead; after them come the control nets (a pipeline's enable, a
buffer's valid bit) whose clock-enable fan-out spreads a large design over the die.
Runs of ``akcel synth`` also keep the first 12 in ``report.json`` (``largest_nets``).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim.fpga import largest_nets  # noqa: E402


def main(argv: list[str]) -> int:
    if not argv or len(argv) > 2:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    path = Path(argv[0])
    netlist = path / "top.json" if path.is_dir() else path
    if not netlist.exists():
        print(
            f"fanout: {netlist} not found (a run folder of akcel synth holds top.json)",
            file=sys.stderr,
        )
        return 1
    count = int(argv[1]) if len(argv) == 2 else 25
    for row in largest_nets(json.loads(netlist.read_text()), count):
        pins = ", ".join(f"{k}: {v}" for k, v in row["by_pin"].items())
        print(f"{row['sinks']:7d}  {row['net'][:72]:72s}  {row['driver']:12s}  {pins}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
