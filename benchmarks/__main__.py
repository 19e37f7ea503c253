"""`make bench`: every benchmark, one `name: value unit` line per figure."""

import importlib
import sys

SUITES = ["benchmarks.offline", "benchmarks.sil", "benchmarks.user_path", "benchmarks.telemetry", "benchmarks.campaign"]
# Run only when named (`python -m benchmarks fuzz`): the fuzz soak takes tens of minutes, `make bench` stays short
OPT_IN = ["benchmarks.fuzz"]


def main(argv: list[str]) -> int:
    chosen = [s for s in SUITES + OPT_IN if (s in SUITES and not argv) or s.rsplit(".", 1)[1] in argv]
    for name in chosen:
        try:
            mod = importlib.import_module(name)
        except ImportError as exc:
            print(f"# {name}: not available ({exc})")
            continue
        print(f"# {name}")
        sys.stdout.flush()
        mod.main()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
