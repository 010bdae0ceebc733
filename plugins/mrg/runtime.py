"""How the network runs on this machine: the arithmetic precision (bfloat16 where the CPU computes
it natively) and the torch threads (the CPUs other processes leave idle, measured from /proc)."""

from __future__ import annotations

PRECISIONS = ("auto", "float32", "bfloat16")


def resolve_precision(precision: str, device: str = "cpu") -> str:
    """float32 or bfloat16: ``auto`` is bfloat16 on a CPU with native bfloat16 arithmetic."""
    if precision not in PRECISIONS:
        raise ValueError(f"mrg_matching.precision must be one of {PRECISIONS}, got {precision!r}")
    if precision != "auto":
        return precision
    if not str(device).startswith("cpu"):
        return "float32"
    return "bfloat16" if native_bfloat16() else "float32"


def native_bfloat16(cpuinfo: str = "/proc/cpuinfo") -> bool:
    """Whether this CPU computes bfloat16 natively (AVX512-BF16 or AMX tiles).

    The precision is part of the estimator's cache key, so it is resolved on every run, cached or
    not: the kernel's CPU flags answer without importing torch (seconds of a fully cached run);
    torch's own check answers where there is no /proc/cpuinfo.
    """
    try:
        with open(cpuinfo, encoding="ascii", errors="replace") as handle:
            for line in handle:
                if line.startswith("flags"):
                    flags = set(line.split(":", 1)[-1].split())
                    return bool(flags & {"avx512_bf16", "amx_tile"})
    except OSError:
        pass
    import torch

    return bool(getattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)()
                or getattr(torch.cpu, "_is_amx_tile_supported", lambda: False)())


def resolve_threads(threads: int, sample_seconds: float = 0.1) -> int:
    """``threads`` when > 0; for 0, the CPUs of this process's affinity that the other processes
    left idle over ``sample_seconds`` (``threads_for_idle``), or 1 where that cannot be measured."""
    if threads > 0:
        return threads
    return IdleCpuProbe().threads(sample_seconds)


class IdleCpuProbe:
    """Measures, from its creation to ``threads()``, how much CPU the other processes use.

    The stage creates one before it builds the network's inputs (numpy and scipy work whose own
    threads are ``workers``) and asks it for torch's thread count after: the input building is the
    sample window, so auto threads cost no waiting (a 0.1 s sleep before). This process's own CPU
    time is subtracted, so its busy input threads do not count as someone else's.
    """

    def __init__(self) -> None:
        import os
        import time

        self.cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        try:
            self._start = (_cpu_ticks(), time.monotonic())
        except (OSError, ValueError, IndexError):  # no /proc (not Linux)
            self._start = None

    def threads(self, min_seconds: float = 0.1) -> int:
        """One thread per CPU left idle by other processes since creation (waits until at least
        ``min_seconds`` have passed: a shorter window holds too few clock ticks); 1 where the
        machine has one CPU or no /proc."""
        import os
        import time

        if self.cpus <= 1 or self._start is None:
            return 1
        before, started = self._start
        elapsed = time.monotonic() - started
        if elapsed < min_seconds:
            time.sleep(min_seconds - elapsed)
            elapsed = time.monotonic() - started
        try:
            after = _cpu_ticks()
        except (OSError, ValueError, IndexError):
            return 1
        other_ticks = (after[0] - before[0]) - (after[1] - before[1])
        busy_elsewhere = max(0.0, other_ticks) / os.sysconf("SC_CLK_TCK") / max(elapsed, 1e-6)
        return threads_for_idle(busy_elsewhere, self.cpus, os.cpu_count() or self.cpus)


def threads_for_idle(busy_elsewhere: float, cpus: int, machine_cpus: int) -> int:
    """Threads for ``cpus`` usable CPUs when other processes keep ``busy_elsewhere`` CPUs of the
    machine's ``machine_cpus`` busy (their busy CPUs may lie inside our affinity): at least 1; a
    CPU counts as idle when at least 0.7 of it is."""
    idle = min(float(cpus), machine_cpus - busy_elsewhere)
    return max(1, int(idle + 0.3))


def _cpu_ticks() -> tuple[float, float]:
    """(busy ticks of all CPUs since boot, ticks this process has run) from /proc."""
    with open("/proc/stat") as stat:
        fields = [float(value) for value in stat.readline().split()[1:9]]
    busy = sum(fields) - fields[3] - fields[4]                         # all but idle and iowait
    with open("/proc/self/stat") as own:
        parts = own.read().rsplit(")", 1)[1].split()
    return busy, float(parts[11]) + float(parts[12])                  # utime + stime
