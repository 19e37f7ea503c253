"""The output conventions every `quadsil` command shares: ``-v``/``-q``, and which lines go to stdout or stderr.

- info lines (what the command is doing) go to stdout as plain lines, exactly as they were printed before;
- warnings and errors go to stderr as ``NAME: message`` (warnings ``NAME: warning: message``);
- ``-q`` hides the info lines (a command still prints its product: tables, metrics, paths; and warnings);
- ``-v`` adds our debug lines and the libraries' warnings, ``-vv`` all the libraries' lines (dask, zenoh,
  matplotlib: only their errors otherwise — dask's "worker still alive after 4 s, killing" at close is no news);
- progress bars (tqdm) are on stderr only when it is a terminal and ``-q`` is not given (CI logs stay clean).

Try it: ``quadsil report /nonexistent`` prints ``quadsil report: no recording directory ...`` on stderr and exits
1; ``quadsil paper --cases case2 --controllers pid --presets default --scenarios paper --duration 5 -q`` prints
only the table; ``tests/test_cli_conventions.py`` checks every command.
"""

from __future__ import annotations

import argparse
import logging
import sys

from tqdm import tqdm

# our packages' loggers follow -v/-q; the libraries' lines (which propagate to the root) are filtered by _Ours
PACKAGES = ("quadsil", "quadsil_lab", "gcs_scripts", "quadsil_common", "autopilot", "simulator")


def add_verbosity(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add ``-v/--verbose`` (repeatable) and ``-q/--quiet`` (exclusive with it) to ``parser``; returns it."""
    g = parser.add_mutually_exclusive_group()
    g.add_argument("-v", "--verbose", action="count", default=0,
                   help="more detail: -v our debug lines, -vv also the libraries'")
    g.add_argument("-q", "--quiet", action="store_true",
                   help="no progress lines or bars: only the results, warnings and errors (on stderr)")
    return parser


class _Console(logging.StreamHandler):
    """A handler on ``sys.stdout`` or ``sys.stderr`` as it is when a record comes (redirections, pytest's capsys);
    it writes through ``tqdm.write`` so that a progress bar on the terminal is redrawn below the line."""

    def __init__(self, which: str):
        self._which = which
        super().__init__()

    @property
    def stream(self):
        return getattr(sys, self._which)

    @stream.setter
    def stream(self, _value) -> None:  # StreamHandler.__init__ assigns one; ours is looked up per record
        pass

    def emit(self, record: logging.LogRecord) -> None:
        try:
            stream = self.stream
            tqdm.write(self.format(record), file=stream)
            stream.flush()
        except Exception:  # noqa: BLE001 — logging's own rule: a broken stream never raises into the caller
            self.handleError(record)


class _Ours(logging.Filter):
    """Records of our packages below ``below``; the libraries' only from ``others`` up (and below ``below``)."""

    def __init__(self, others: int, below: int = logging.CRITICAL + 1):
        super().__init__()
        self.others, self.below = others, below

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno >= self.below:
            return False
        ours = record.name.split(".", 1)[0] in PACKAGES
        return ours or record.levelno >= self.others


class _ErrFormatter(logging.Formatter):
    def __init__(self, name: str):
        super().__init__("%(message)s")
        self.name = name

    def format(self, record: logging.LogRecord) -> str:
        tag = "warning: " if record.levelno == logging.WARNING else ""
        return f"{self.name}: {tag}{super().format(record)}"


def level_of(args) -> int:
    """The level our loggers get from ``args.quiet`` / ``args.verbose``."""
    if getattr(args, "quiet", False):
        return logging.WARNING
    return logging.DEBUG if getattr(args, "verbose", 0) else logging.INFO


def setup_logging(args, name: str) -> None:
    """Configure the root logger for the command ``name`` (e.g. ``"quadsil report"``) as ``args`` says: below
    WARNING to stdout as the bare message, WARNING and above to stderr prefixed by ``name``. Replaces what an
    earlier call installed (in-process callers run several commands)."""
    reset_logging()
    verbose = getattr(args, "verbose", 0)
    others = logging.NOTSET if verbose >= 2 else logging.WARNING if verbose else logging.ERROR
    root = logging.getLogger()
    out = _Console("stdout")
    out.addFilter(_Ours(others, below=logging.WARNING))
    out.setFormatter(logging.Formatter("%(message)s"))
    err = _Console("stderr")
    err.setLevel(logging.WARNING)
    err.addFilter(_Ours(others))
    err.setFormatter(_ErrFormatter(name))
    root.addHandler(out)
    root.addHandler(err)
    root.setLevel(logging.DEBUG if verbose >= 2 else logging.WARNING)
    for p in PACKAGES:
        logging.getLogger(p).setLevel(level_of(args))


def reset_logging() -> None:
    """Undo :func:`setup_logging`: our handlers removed, our packages' levels back to the root's."""
    root = logging.getLogger()
    for h in [h for h in root.handlers if isinstance(h, _Console)]:
        root.removeHandler(h)
    for p in PACKAGES:
        logging.getLogger(p).setLevel(logging.NOTSET)


def verbosity_args(args) -> list[str]:
    """The ``-q`` / ``-v`` options that pass ``args``' verbosity on to another command's ``main``."""
    if getattr(args, "quiet", False):
        return ["-q"]
    return ["-v"] * getattr(args, "verbose", 0)


def show_progress(args) -> bool:
    """Whether a progress bar is wanted: stderr is a terminal and ``-q`` was not given."""
    isatty = getattr(sys.stderr, "isatty", None)
    return not getattr(args, "quiet", False) and bool(isatty and isatty())
