"""The benchmarks' shared harness: threads, timed repeats, a printed table and JSON, ratios to a same-run baseline.

Every script in ``benchmarks/`` imports this file as a sibling module (``python benchmarks/NAME.py`` puts
``benchmarks/`` first on ``sys.path``; nothing edits it) and follows one shape::

    import harness

    def main(argv=None) -> int:
        ap = harness.parser(__doc__, repeats=5, quick="fewer rows")  # --threads --repeats --quick --json
        args = ap.parse_args(argv)
        harness.set_threads(args.threads[0])
        report = harness.Report("bench_x", args)
        t = harness.measure({"baseline": f0, "this": f1}, repeats=args.repeats)
        report.add("baseline", t["baseline"].best * 1e3, "ms")
        report.add("this", t["this"].best * 1e3, "ms", baseline="baseline")
        return report.finish()

* :func:`parser`: the common flags. ``--threads N [N ...]`` (torch intra-op threads; ONNX Runtime sessions take
  the same number where a script makes them), ``--repeats``, ``--quick`` (the script's smallest setting, a smoke
  run that ends in seconds), ``--json PATH``.
* :func:`set_threads`: torch's and OpenCV's thread counts (torch only when the script has imported it, so that the
  torch-free benchmarks stay torch-free).
* :func:`measure`: each callable timed ``repeats`` times after a warm-up, the callables interleaved (round r runs
  every one once, so a change in the shared machine's load falls on all of them alike); wall clock and the
  process's CPU time (all its threads: an intra-op pool's too), per call; the best and the median.
* :func:`timed`: one call of a long step (a fit, a training run), its result and its wall seconds.
* :class:`Report`: one row per figure, each with a value, a unit and optionally the name of its *baseline*, a row
  of the same group measured in the same run; the ratio is ``value / baseline value``. :meth:`Report.finish`
  prints a markdown table per group and writes ``--json``: the rows, the command line, the machine, the library
  versions, the thread count and the load average before and after.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["Report", "Row", "Timing", "measure", "parser", "set_threads", "timed"]


def parser(doc: str | None, *, repeats: int = 3, threads: tuple[int, ...] = (1,), quick: str | None = None
           ) -> argparse.ArgumentParser:
    """An ``ArgumentParser`` with the shared flags; ``doc`` (the script's docstring) is its description.

    Args:
        doc: the script's ``__doc__``; its first line is the description, the rest the epilog.
        repeats: the default of ``--repeats``.
        threads: the default of ``--threads``.
        quick: what ``--quick`` does in this script (its help text); None: the script's defaults are already quick,
            and ``--quick`` only keeps them.
    """
    head, _, rest = (doc or "").strip().partition("\n")
    ap = argparse.ArgumentParser(description=head, epilog=rest.strip() or None,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    g = ap.add_argument_group("harness")
    g.add_argument("--threads", type=int, nargs="+", default=list(threads), metavar="N",
                   help=f"torch (and ONNX Runtime) intra-op threads (default: {' '.join(map(str, threads))})")
    g.add_argument("--repeats", type=int, default=repeats, help=f"timed runs of each row (default: {repeats})")
    g.add_argument("--quick", action="store_true",
                   help=f"the smallest setting, a smoke run: {quick}" if quick else "the defaults are quick already")
    g.add_argument("--json", type=Path, metavar="PATH", help="also write the figures here")
    return ap


def set_threads(n: int) -> int:
    """Torch's intra-op threads (if the script imported torch) and OpenCV's, to ``n``; returns ``n``."""
    if n < 1:
        raise SystemExit(f"--threads: each count must be >= 1, got {n}")
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(n)
    cv2 = sys.modules.get("cv2")
    if cv2 is not None:
        cv2.setNumThreads(n)
    return n


@dataclass(frozen=True)
class Timing:
    """Seconds per call, one entry per repeat: ``wall`` (``perf_counter``) and ``cpu`` (``process_time``: every
    thread of the process)."""

    wall: tuple[float, ...]
    cpu: tuple[float, ...]

    @property
    def best(self) -> float:
        return min(self.wall)

    @property
    def median(self) -> float:
        return statistics.median(self.wall)

    @property
    def cpu_best(self) -> float:
        return min(self.cpu)

    @property
    def cpu_median(self) -> float:
        return statistics.median(self.cpu)


def measure(fns: Mapping[str, Callable[[], Any]], *, repeats: int, number: int | Mapping[str, int] = 1,
            warmup: int = 1, sync: Callable[[], Any] | None = None) -> dict[str, Timing]:
    """Time each callable: ``warmup`` untimed calls, then ``repeats`` rounds, each round timing ``number`` calls of
    every callable in turn (interleaved). ``number`` may differ per name; ``sync`` runs after each timed block
    (e.g. ``torch.cuda.synchronize``). Returns ``{name: Timing}`` in seconds per call."""
    if repeats < 1:
        raise SystemExit(f"--repeats must be >= 1, got {repeats}")
    counts = {name: number[name] if isinstance(number, Mapping) else int(number) for name in fns}
    for name, fn in fns.items():
        for _ in range(warmup):
            fn()
    if sync is not None:
        sync()
    wall: dict[str, list[float]] = {name: [] for name in fns}
    cpu: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            n = counts[name]
            t0, c0 = time.perf_counter(), time.process_time()
            for _ in range(n):
                fn()
            if sync is not None:
                sync()
            wall[name].append((time.perf_counter() - t0) / n)
            cpu[name].append((time.process_time() - c0) / n)
    return {name: Timing(tuple(wall[name]), tuple(cpu[name])) for name in fns}


def timed(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> tuple[Any, float]:
    """``fn(*args, **kwargs)`` once: ``(its result, wall seconds)``. For steps too long to repeat."""
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0


@dataclass
class Row:
    """One figure: ``value`` in ``unit``; ``baseline`` names a row of the same ``group`` (its ratio's denominator)."""

    group: str
    name: str
    value: float
    unit: str
    baseline: str | None = None
    ratio: float | None = None
    extra: dict = field(default_factory=dict)


def _versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for mod in ("torchsil", "torch", "numpy", "cv2", "onnxruntime", "kornia"):
        m = sys.modules.get(mod)
        if m is not None:
            out[mod] = str(getattr(m, "__version__", "?"))
    return out


def _load() -> float | None:
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:  # not on this platform
        return None


class Report:
    """The figures of one benchmark run: :meth:`add` them, :meth:`note` what a reader needs, :meth:`finish`."""

    def __init__(self, name: str, args: argparse.Namespace | None = None) -> None:
        self.name = name
        self.args = args
        self.rows: list[Row] = []
        self.notes: list[str] = []
        self.data: dict[str, Any] = {}
        self.load_before = _load()
        self.started = time.perf_counter()

    def add(self, name: str, value: float, unit: str, *, baseline: str | None = None, group: str = "",
            **extra: Any) -> Row:
        """A figure; ``baseline``: the name of the row (same ``group``, added before or after) it is compared with.
        ``extra``: more columns of the row, printed after the ratio and kept in the JSON."""
        row = Row(group, name, float(value), unit, baseline, None, dict(extra))
        self.rows.append(row)
        return row

    def note(self, text: str) -> None:
        """A line printed under the tables and kept in the JSON (what was skipped, what a figure means)."""
        self.notes.append(text)

    def _ratios(self) -> None:
        index = {(r.group, r.name): r for r in self.rows}
        for r in self.rows:
            if r.baseline is None:
                continue
            base = index.get((r.group, r.baseline))
            if base is None:
                raise KeyError(f"row {r.name!r} names baseline {r.baseline!r}, which group {r.group!r} lacks")
            r.ratio = r.value / base.value if base.value else float("nan")

    def table(self) -> str:
        """The rows as markdown, one table per group (in the order groups first appear)."""
        self._ratios()
        out = []
        for group in dict.fromkeys(r.group for r in self.rows):
            rows = [r for r in self.rows if r.group == group]
            keys = list(dict.fromkeys(k for r in rows for k in r.extra))
            if group:
                out.append(f"\n{group}\n")
            out.append("| figure | value | unit | baseline | ratio |" + "".join(f" {k} |" for k in keys))
            out.append("|---|---:|---|---|---:|" + "---|" * len(keys))
            for r in rows:
                ratio = "" if r.ratio is None else f"{r.ratio:.3g}×"
                out.append(f"| {r.name} | {_fmt(r.value)} | {r.unit} | {r.baseline or ''} | {ratio} |"
                           + "".join(f" {_fmt(r.extra.get(k, ''))} |" for k in keys))
        return "\n".join(out)

    def finish(self) -> int:
        """Print the tables and notes; write ``--json`` when given. Returns 0 (the script's exit status)."""
        text = self.table()
        load_after = _load()
        threads = sys.modules["torch"].get_num_threads() if "torch" in sys.modules else None
        print(f"\n{self.name}: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch threads "
              f"{threads}, load average {self.load_before} before, {load_after} after, "
              f"{time.perf_counter() - self.started:.0f} s")
        print(text)
        for n in self.notes:
            print(f"\n{n}")
        path = getattr(self.args, "json", None)
        if path is not None:
            payload = {"benchmark": self.name, "argv": sys.argv,
                       "args": {k: _plain(v) for k, v in vars(self.args).items()},
                       "machine": {"processor": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                                   "platform": platform.platform()},
                       "versions": _versions(), "torch_threads": threads,
                       "load_average": [self.load_before, load_after],
                       "seconds": round(time.perf_counter() - self.started, 1),
                       "rows": [{"group": r.group, "name": r.name, "value": r.value, "unit": r.unit,
                                 "baseline": r.baseline, "ratio": r.ratio, **{k: _plain(v) for k, v in r.extra.items()}}
                                for r in self.rows],
                       "notes": self.notes, "data": _plain(self.data)}
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(payload, indent=1, allow_nan=True) + "\n")
            print(f"\nwrote {path}")
        return 0


def _fmt(v: Any) -> str:
    if isinstance(v, bool) or not isinstance(v, float):
        return str(v)
    if v != v:  # nan
        return "–"
    a = abs(v)
    if a >= 1000:
        return f"{v:,.0f}"
    if a >= 100:
        return f"{v:.1f}"
    if a >= 1:
        return f"{v:.3g}" if a < 10 else f"{v:.2f}"
    return f"{v:.4g}"


def _plain(v: Any) -> Any:
    """JSON-able: paths as strings, tuples as lists, numpy / torch scalars as numbers, dicts recursively."""
    if isinstance(v, Path):
        return str(v)
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if hasattr(v, "item") and callable(v.item) and getattr(v, "ndim", 1) == 0:
        return v.item()
    if isinstance(v, (str, int, float, bool)) or v is None:
        return v
    return str(v)
