"""What the ``mahf`` subcommands share: options generated from :class:`RunParams`, the
inputs a pattern names, the executor of ``--workers`` / ``--scheduler`` and the progress bar."""

from __future__ import annotations

import argparse
import glob
import sys
import time
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

from mahf.formats import INPUT_SUFFIXES
from mahf.params import RunParams


def add_run_options(p: argparse.ArgumentParser) -> None:
    """One option per field of :class:`mahf.params.RunParams`: its name with dashes, its
    type, choices, default and description (the model is the only definition)."""
    for name, info in RunParams.model_fields.items():
        flag = "--" + name.replace("_", "-")
        kind, default = info.annotation, info.default
        text = info.description or ""
        if get_origin(kind) is Literal:
            p.add_argument(flag, choices=get_args(kind), default=default,
                           help=f"{text} (default {default})")
        elif kind is bool:
            p.add_argument(flag, action=argparse.BooleanOptionalAction, default=default,
                           help=text)
        elif get_origin(kind) is list:
            p.add_argument(flag, type=float, nargs="+", default=default, metavar="T",
                           help=f"{text} (default {' '.join(f'{v:g}' for v in default)})")
        elif kind in (int, float):
            p.add_argument(flag, type=kind, default=default,
                           help=f"{text} (default {default:g})")
        else:
            p.add_argument(flag, default=default, help=text)


def run_params(args: argparse.Namespace) -> RunParams:
    """The parsed options as :class:`RunParams` (pydantic checks every limit)."""
    return RunParams(**{name: getattr(args, name) for name in RunParams.model_fields})


class ProgressBar:
    """Stage progress on stderr: a tqdm bar on a terminal, else a line every
    :data:`LINE_SECONDS` (for logs and CI); nothing when quiet."""

    LINE_SECONDS = 10.0
    # the filter's projected seconds, past this many times the estimate, are said again, once
    # a fifth of it and REESTIMATE_AFTER seconds are done (a start is no evidence)
    REESTIMATE = 1.5
    REESTIMATE_AFTER = 5.0

    def __init__(self, enabled: bool, terminal: bool = True, clock=time.monotonic) -> None:
        self.bar = None
        self.enabled = enabled
        self.lines = enabled and not terminal
        self.clock = clock
        self.started = self.last = clock()
        # the estimate of the filter (seconds) and when the filter started: its projection
        # from the fraction done is compared with it as the run goes
        self.expected: float | None = None
        self.filter_started: float | None = None
        if enabled and terminal:
            from tqdm import tqdm

            self.bar = tqdm(total=100, file=sys.stderr, leave=False, unit="%",
                            bar_format="{desc:<8} {bar} {percentage:3.0f}% {elapsed}<{remaining}")
        self.weights = {"load": (0, 5), "clean": (5, 10), "filter": (10, 92), "save": (92, 100)}

    def reestimate(self, fraction: float) -> str | None:
        """The filter's new expected seconds in words, once its projection from the fraction
        done (at least a fifth, and :data:`REESTIMATE_AFTER` seconds) passes
        :data:`REESTIMATE` times the last estimate (a machine that became busier after the run
        started); None while it keeps to it."""
        if self.expected is None or self.filter_started is None or fraction < 0.2:
            return None
        elapsed = self.clock() - self.filter_started
        if elapsed < self.REESTIMATE_AFTER:
            return None
        projected = elapsed / fraction
        if projected <= self.REESTIMATE * self.expected:
            return None
        self.expected = projected
        return (f"mahf: the filter now expects about {projected:.0f} s in all "
                f"({100 * fraction:.0f}% done): the machine is busier than when it started")

    def __call__(self, stage: str, fraction: float) -> None:
        if stage == "filter":
            if self.filter_started is None:
                self.filter_started = self.clock()
            note = self.reestimate(fraction)
            if note and self.enabled:
                self.write(note)
        if self.lines:
            now = self.clock()
            if now - self.last >= self.LINE_SECONDS:
                self.last = now
                print(f"mahf: {stage} {100 * min(max(fraction, 0.0), 1.0):.0f}% "
                      f"({now - self.started:.0f} s)", file=sys.stderr, flush=True)
            return
        if self.bar is None:
            return
        low, high = self.weights.get(stage, (0, 100))
        self.bar.set_description_str(stage)
        self.bar.n = int(low + (high - low) * min(max(fraction, 0.0), 1.0))
        self.bar.refresh()

    def write(self, text: str) -> None:
        if self.bar is not None:
            self.bar.write(text, file=sys.stderr)
        else:
            print(text, file=sys.stderr)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def inputs(patterns: list[str]) -> list[Path]:
    """The files the command's INPUT arguments name: files as given, the meshes and point
    clouds directly in a folder (sorted), the matches of a glob pattern; no file twice.

    Raises
    ------
    FileNotFoundError
        For a name that is no file or folder and matches nothing.
    ValueError
        For a folder or pattern with no mesh in it.
    """
    found: list[Path] = []
    for pattern in patterns:
        path = Path(pattern)
        if path.is_dir():
            listed = sorted(p for p in path.iterdir()
                            if p.is_file() and p.suffix.lower() in INPUT_SUFFIXES)
            if not listed:
                raise ValueError(f"{path} is a folder with no mesh or point cloud in it")
            found += listed
        elif path.exists() or not glob.has_magic(pattern):
            if not path.exists():
                raise FileNotFoundError(f"no such file: {pattern}")
            found.append(path)
        else:
            matches = sorted(Path(p) for p in glob.glob(pattern, recursive=True)
                             if Path(p).is_file() and Path(p).suffix.lower() in INPUT_SUFFIXES)
            if not matches:
                raise FileNotFoundError(f"no mesh or point cloud matches {pattern}")
            found += matches
    unique: dict[Path, Path] = {}
    for path in found:
        unique.setdefault(path.resolve(), path)
    return list(unique.values())


def executor(args: argparse.Namespace) -> Any:
    """``--workers N`` processes, or the client of the ``--scheduler`` cluster."""
    from .engine.parallel import executor as choose

    return choose(args.workers, getattr(args, "scheduler", None) or None,
                  ("--workers", "--scheduler"))
