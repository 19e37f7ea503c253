"""Run a command with CPU hogs beside it: ``python tests/hog.py N -- CMD ...`` (``make test-loaded``).

N busy-looping processes (pure Python, no I/O) run for as long as CMD does and are stopped by their pids when it
ends, also on Ctrl-C or an error; each also stops itself after MAX_S, whatever happens to this process. The exit
status is CMD's. The suite's flights are lockstep, so their results must not change under the hogs; only the
few wall-clock bounds widen, by the load factor of tests/timing.py.
"""

from __future__ import annotations

import subprocess
import sys

MAX_S = 3 * 3600  # a hog's own end, in case this process dies without stopping it
_HOG = f"import time\nend = time.monotonic() + {MAX_S}\nwhile time.monotonic() < end:\n    pass\n"


def main(argv: list[str]) -> int:
    if len(argv) < 3 or argv[1] != "--" or not argv[0].isdigit():
        print("usage: python tests/hog.py N -- CMD [ARG ...]", file=sys.stderr)
        return 2
    hogs = [subprocess.Popen([sys.executable, "-c", _HOG]) for _ in range(int(argv[0]))]
    print(f"hog: {len(hogs)} busy process(es), pids {[h.pid for h in hogs]}", file=sys.stderr)
    try:
        return subprocess.call(argv[2:])
    except KeyboardInterrupt:
        return 130
    finally:
        for h in hogs:
            h.kill()
            h.wait()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
