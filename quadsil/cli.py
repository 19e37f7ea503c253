"""The `quadsil` command: one entry point with a subcommand per job, like `px4` or `sim_vehicle.py`.

    quadsil up          start a vehicle (simulator + autopilot) for instance N
    quadsil fly         upload a rectangular mission (or a mission file), fly it, report
    quadsil compare     fly the same mission once per controller type and compare
    quadsil paper       offline reproduction of the paper's case studies (table + figures)
    quadsil paper-ablation  why the paper's gains fly as they do: one change at a time
    quadsil tune        fair tuning of every controller with the same optimizer and cost
    quadsil campaign    many offline flights from a SPEC on dask.distributed (table + figures)
    quadsil montecarlo  every controller over sampled model mismatch, with bootstrap CIs
    quadsil telemetry   live summary and recording of the Zenoh telemetry
    quadsil report      figures and metrics from a recording
    quadsil demo        what `make demo` runs
"""

from __future__ import annotations

import importlib
import sys

COMMANDS = {
    "up": "quadsil.launcher",
    "fly": "gcs_scripts.fly_rectangle",
    "compare": "quadsil.compare",
    "paper": "quadsil_lab.paper",
    "paper-ablation": "quadsil_lab.paper:ablation_main",
    "tune": "quadsil_lab.tune",
    "campaign": "quadsil_lab.campaign",
    "montecarlo": "quadsil_lab.montecarlo",
    "telemetry": "gcs_scripts.telemetry",
    "report": "gcs_scripts.report",
    "demo": "quadsil.demo",
}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if argv else 2
    cmd, rest = argv[0], argv[1:]
    if cmd in ("-V", "--version"):
        from quadsil import __version__

        print(f"quadsil {__version__}")
        return 0
    if cmd not in COMMANDS:
        print(f"quadsil: unknown command {cmd!r}; one of: {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    module_name, _, func = COMMANDS[cmd].partition(":")
    module = importlib.import_module(module_name)
    return int(getattr(module, func or "main")(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
