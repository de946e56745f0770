"""A fixed-rate task scheduler in the manner of ArduPilot's AP_Scheduler.

The vehicle declares every periodic task once in a table (function, rate,
time budget, priority). Each call of :meth:`Scheduler.tick` is one main-loop
iteration at ``SCHED_LOOP_RATE``; a task runs in the first tick at or after
its due time, in priority order.

Two kinds of figures are kept. *Slips* (a task ran later than one of its own
periods after its due time) are counted in simulated time, so they are the
same on every run. *Overruns* (a task took longer than its budget) and the
*load* (firmware time per loop period) are host CPU time: they tell how the
code performs on this computer and are therefore never allowed to change
what the vehicle does.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from .enums import Severity
from .params import ParamDef, ParamType, param

PARAMS: list[ParamDef] = [
    param("SCHED_LOOP_RATE", ParamType.INT16, 100, 50, 400, "Hz", "Main loop rate (takes effect at boot)",
          reboot_required=True),
    param("SCHED_DEBUG", ParamType.INT8, 0, 0, 3, "", "Scheduler debug: 1 reports load and slips, 2 also per-task overruns, every 10 s; 3 also logs host timing in PM (breaks log determinism)"),
]


@dataclass(frozen=True, slots=True)
class Task:
    """One periodic task: ``fn()`` at ``rate_hz``, expected to take ``budget_us``.

    ``rate_hz`` 0 means every loop. Lower ``priority`` numbers run first.
    """

    fn: Callable[[], object]
    name: str
    rate_hz: float
    budget_us: int
    priority: int


@dataclass(slots=True)
class TaskStats:
    """Counters of one task since the last :meth:`Scheduler.take_period_stats`."""

    runs: int = 0
    slips: int = 0
    overruns: int = 0
    max_us: float = 0.0
    total_us: float = 0.0


@dataclass(slots=True)
class PeriodStats:
    """What the scheduler saw over one reporting period (the PM log message)."""

    loops: int
    slips: int
    overruns: int
    long_loops: int
    max_loop_us: float
    load_pct: float


@dataclass(slots=True)
class _Slot:
    task: Task
    interval_us: int
    next_due_us: int
    stats: TaskStats = field(default_factory=TaskStats)


class Scheduler:
    """Runs the task table once per main-loop tick.

    Parameters
    ----------
    tasks:
        The task table; the order within one priority is kept.
    loop_rate_hz:
        Main-loop rate (``SCHED_LOOP_RATE``).
    measure_host_time:
        Time each task with the host's performance counter. The figures only
        feed statistics (never control), but they differ from run to run.
    """

    def __init__(self, tasks: list[Task], loop_rate_hz: int, measure_host_time: bool = True) -> None:
        self.loop_rate_hz = loop_rate_hz
        self.loop_period_us = 1_000_000 // loop_rate_hz
        self.measure_host_time = measure_host_time
        ordered = sorted(enumerate(tasks), key=lambda it: (it[1].priority, it[0]))
        self._slots = [
            _Slot(task, self._interval_us(task.rate_hz), 0) for _, task in ordered
        ]
        self._loops = 0
        self._long_loops = 0
        self._max_loop_us = 0.0
        self._busy_us = 0.0

    def _interval_us(self, rate_hz: float) -> int:
        if rate_hz <= 0 or rate_hz >= self.loop_rate_hz:
            return self.loop_period_us
        return int(round(1_000_000 / rate_hz))

    def tick(self, now_us: int) -> None:
        """Run every task that is due at ``now_us`` (simulated microseconds)."""
        clock = time.perf_counter
        measure = self.measure_host_time
        loop_start = clock() if measure else 0.0
        for slot in self._slots:
            if now_us < slot.next_due_us:
                continue
            stats = slot.stats
            late_us = now_us - slot.next_due_us
            if late_us >= slot.interval_us and slot.next_due_us:
                stats.slips += 1
            # Keep the task on its own grid, skipping the periods it missed.
            slot.next_due_us += slot.interval_us * (1 + late_us // slot.interval_us)
            if measure:
                t0 = clock()
                slot.task.fn()
                used_us = (clock() - t0) * 1e6
                stats.total_us += used_us
                if used_us > stats.max_us:
                    stats.max_us = used_us
                if used_us > slot.task.budget_us:
                    stats.overruns += 1
            else:
                slot.task.fn()
            stats.runs += 1
        self._loops += 1
        if measure:
            loop_us = (clock() - loop_start) * 1e6
            self._busy_us += loop_us
            if loop_us > self._max_loop_us:
                self._max_loop_us = loop_us
            if loop_us > self.loop_period_us:
                self._long_loops += 1

    def task_stats(self) -> dict[str, TaskStats]:
        """Per-task counters of the current period, by task name."""
        return {slot.task.name: slot.stats for slot in self._slots}

    def take_period_stats(self) -> PeriodStats:
        """Summarise and reset the counters of the period that just ended."""
        loops = max(self._loops, 1)
        period = PeriodStats(
            loops=self._loops,
            slips=sum(s.stats.slips for s in self._slots),
            overruns=sum(s.stats.overruns for s in self._slots),
            long_loops=self._long_loops,
            max_loop_us=self._max_loop_us,
            load_pct=100.0 * self._busy_us / (loops * self.loop_period_us),
        )
        for slot in self._slots:
            slot.stats = TaskStats()
        self._loops = 0
        self._long_loops = 0
        self._max_loop_us = 0.0
        self._busy_us = 0.0
        return period


class LoadReport:
    """Once a second: the load figure, the SCHED_DEBUG texts every 10 s, and the PM log message.

    Parameters
    ----------
    scheduler: the scheduler whose period figures are taken.
    values: the parameter values (SCHED_DEBUG, read live).
    time_us: the firmware's clock.
    send_text: STATUSTEXT out (severity, text).
    log_pm: writes PM (stats, host_timing), or None without a log.
    """

    def __init__(self, scheduler: Scheduler, values: dict[str, float | int], time_us: Callable[[], int],
                 send_text: Callable[[int, str], None],
                 log_pm: Callable[[PeriodStats, bool], None] | None) -> None:
        self._scheduler = scheduler
        self._values = values
        self._time_us = time_us
        self._send_text = send_text
        self._log_pm = log_pm
        #: The last period's main-loop load (%): host CPU time per loop period.
        self.load_pct = 0.0

    def run(self) -> None:
        """The 1 Hz task."""
        scheduler = self._scheduler
        tasks = scheduler.task_stats()
        stats = scheduler.take_period_stats()
        if stats.loops == 0:
            return  # the first tick after boot: no period to report yet
        self.load_pct = stats.load_pct
        debug = int(self._values["SCHED_DEBUG"])
        say = self._send_text
        if debug and self._time_us() % 10_000_000 < 1_000_000:
            say(Severity.DEBUG, f"Sched: load {stats.load_pct:.1f}% max {stats.max_loop_us:.0f}us "
                                f"long {stats.long_loops} slips {stats.slips} ovr {stats.overruns}")
            if debug >= 2:
                for name, ts in tasks.items():
                    if ts.overruns or ts.slips:
                        say(Severity.DEBUG, f"Sched: {name} over budget {ts.overruns}x, "
                                            f"slipped {ts.slips}x, mean {ts.total_us / max(ts.runs, 1):.0f}us "
                                            f"max {ts.max_us:.0f}us")
        if self._log_pm is not None:
            self._log_pm(stats, debug >= 3)
