"""python -m dashboards {record,snapshot,demo,experiment,proxy,offline} ...

``record`` and ``snapshot`` live here; ``demo`` and ``experiment`` dispatch
lazily to ``dashboards.runs.demo:main(argv)`` and ``dashboards.runs.experiments:main(argv)``.
"""

from __future__ import annotations

import importlib
import sys

USAGE = """usage: python -m dashboards <command> [options]

commands:
  record      subscribe to Zenoh telemetry and write a Rerun .rrd
  snapshot    render a .rrd to a PNG without a display
  demo        run netem, slave, master and the recorder on loopback
  experiment  the paper's experiments (table2, pf-vs-ekf, figures) and the closed-loop stability sweep
  offline     one run of the offline driver (simulated time), or its speed benchmark (--bench N)
  proxy       the netem proxy (python -m netem options) publishing its delays to Zenoh
  soak        slave, proxy and master for --minutes M, printing each one's memory (RSS) and its slope

python -m dashboards <command> --help for the options of one command."""

_LAZY = {"demo": "dashboards.runs.demo", "experiment": "dashboards.runs.experiments", "proxy": "dashboards.runs.proxy",
         "offline": "dashboards.runs.offline", "soak": "dashboards.runs.soak"}


def _lazy(command: str, argv: list[str]) -> int:
    modname = _LAZY[command]
    try:
        mod = importlib.import_module(modname)
    except ModuleNotFoundError as e:
        if e.name == modname:
            print(f"python -m dashboards {command}: {modname} is not available in this checkout "
                  f"(module {modname} not found)", file=sys.stderr)
            return 2
        raise
    fn = getattr(mod, "main", None)
    if fn is None:
        print(f"python -m dashboards {command}: {modname} has no main(argv)", file=sys.stderr)
        return 2
    rc = fn(argv)
    return int(rc or 0)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(USAGE)
        return 0 if argv else 2
    command, rest = argv[0], argv[1:]
    if command == "record":
        from dashboards.viz.recorder import main as record_main
        return record_main(rest)
    if command == "snapshot":
        from dashboards.viz.snapshot import main as snapshot_main
        return snapshot_main(rest)
    if command in _LAZY:
        return _lazy(command, rest)
    print(f"python -m dashboards: error: unknown command {command!r}; choose from record, snapshot, "
          f"{', '.join(_LAZY)} (see --help)", file=sys.stderr)
    return 2


if __name__ == "__main__":
    from predict.cli import run
    run(main)
