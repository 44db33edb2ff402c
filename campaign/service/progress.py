"""Progress of a running campaign: a rich live view, or plain log lines.

The scheduler calls ``update(view)`` about four times a second with a plain
dict (see :meth:`campaign.service.scheduler.Scheduler.view`); the display decides what
to draw and how often. Nothing here touches the chains or the store.

* On a terminal: a rich ``Live`` table per chain (step/budget, best and
  current objective, acceptance rate, failures by status), per worker the age
  of its current task (amber past half the deadline, red past it), and a
  footer with throughput and ETA.
* Otherwise (batch logs): one line every ``log_interval_s`` seconds.
"""

from __future__ import annotations

import math
import sys
import time

from campaign.service.evaluator import OK

#: Most chain rows drawn in the live view.
MAX_CHAIN_ROWS = 24


def make_progress(mode, log_interval_s=10.0, deadline_s=None, stream=None):
    """The display for ``mode`` (auto | live | log | quiet)."""
    stream = sys.stderr if stream is None else stream
    if mode == "auto":
        mode = "live" if getattr(stream, "isatty", lambda: False)() else "log"
    if mode == "quiet":
        return QuietProgress()
    if mode == "live":
        return LiveProgress(deadline_s, stream)
    return LogProgress(log_interval_s, stream)


class QuietProgress:
    def update(self, view):
        pass

    def close(self):
        pass


class LogProgress:
    """One summary line every ``interval`` seconds (and a last one at close)."""

    def __init__(self, interval, stream):
        self.interval, self.stream = interval, stream
        self.next = 0.0
        self.view = None

    def update(self, view):
        self.view = view
        now = time.monotonic()
        if now >= self.next:
            self.next = now + self.interval
            self._emit()

    def _emit(self):
        if self.view is not None:
            print(summary_line(self.view), file=self.stream, flush=True)

    def close(self):
        self._emit()


def summary_line(view):
    """A one-line status of the whole campaign."""
    chains = view["chains"]
    steps = sum(c["step"] for c in chains)
    budget = sum(c["budget"] for c in chains)
    finite = [c for c in chains if math.isfinite(c["best"])]
    best = min(finite, key=lambda c: c["best"]) if finite else None
    best_text = f"best {best['best']:.6g} (chain {best['chain_id']})" if best else "best -"
    failures = failure_counts(chains)
    fail_text = ", ".join(f"{k} {v}" for k, v in sorted(failures.items())) or "none"
    done = sum(c["done"] for c in chains)
    return (
        f"[{time.strftime('%H:%M:%S')}] steps {steps}/{budget} ({100.0 * steps / max(1, budget):.1f}%), "
        f"chains done {done}/{len(chains)}, {best_text}, {view['evaluations']} evaluations "
        f"at {view['throughput']:.2f}/s, failures: {fail_text}, ETA {format_duration(view['eta'])}"
    )


def failure_counts(chains):
    out = {}
    for c in chains:
        for status, n in c["counts"].items():
            if status != OK:
                out[status] = out.get(status, 0) + n
    return out


def format_duration(seconds):
    if not math.isfinite(seconds):
        return "-"
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{s:02d}s"


class LiveProgress:
    """A rich ``Live`` view, redrawn at most 4 times a second."""

    def __init__(self, deadline_s, stream):
        from rich.console import Console
        from rich.live import Live

        self.deadline_s = deadline_s
        self.console = Console(file=stream)
        self.live = Live(console=self.console, auto_refresh=False, transient=False)
        self.live.start()

    def update(self, view):
        self.live.update(self.render(view), refresh=True)

    def close(self):
        self.live.stop()

    def render(self, view):
        from rich.console import Group

        return Group(self._chains_table(view), self._workers_table(view), summary_line(view))

    def _chains_table(self, view):
        from rich.table import Table

        table = Table(title="chains", expand=False, pad_edge=False)
        for name in ("chain", "step / budget", "best", "current", "accept", "failures"):
            table.add_column(name, justify="right" if name != "failures" else "left")
        chains = view["chains"]
        for c in chains[:MAX_CHAIN_ROWS]:
            fails = ", ".join(f"{k} {v}" for k, v in sorted(c["counts"].items()) if k != OK)
            table.add_row(
                str(c["chain_id"]) + (" ✓" if c["done"] else ""),
                f"{_bar(c['step'], c['budget'])} {c['step']}/{c['budget']}",
                _num(c["best"]), _num(c["current"]), f"{100 * c['accept_rate']:.1f}%", fails or "-",
            )
        if len(chains) > MAX_CHAIN_ROWS:
            table.add_row("…", f"{len(chains) - MAX_CHAIN_ROWS} more", "", "", "", "")
        return table

    def _workers_table(self, view):
        from rich.table import Table

        table = Table(title="workers", expand=False, pad_edge=False)
        table.add_column("worker", justify="right")
        table.add_column("task age", justify="right")
        for w, age in sorted(view["workers"].items()):
            table.add_row(str(w), self._age(age))
        return table

    def _age(self, age):
        if age is None:
            return "[dim]idle[/dim]"
        text = f"{age:.1f} s"
        if self.deadline_s:
            if age > self.deadline_s:
                return f"[red]{text}[/red]"
            if age > 0.5 * self.deadline_s:
                return f"[yellow]{text}[/yellow]"
        return text


def _bar(done, total, width=12):
    filled = int(width * min(1.0, done / max(1, total)))
    return "█" * filled + "░" * (width - filled)


def _num(x):
    return f"{x:.5g}" if math.isfinite(x) else "-"
