"""What this machine's CPU is, where it matters: a build's bytes (the registry's pins name the platform
that made them) and whether bf16 matrix products have instructions here (the neural methods' precision)."""

from __future__ import annotations

import platform
from pathlib import Path


def cpu_info(cpuinfo: str | None = None) -> tuple[str, set[str]]:
    """The CPU vendor (lower case, "" if unknown) and its feature flags, from ``cpuinfo`` (default:
    /proc/cpuinfo, where there is one)."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            cpuinfo = ""
    vendor, flags = "", set()
    for line in cpuinfo.splitlines():
        key, _, value = line.partition(":")
        if key.strip() == "vendor_id" and not vendor:
            vendor = value.strip().lower()
        elif key.strip() in ("flags", "Features") and not flags:
            flags = set(value.split())
    return vendor, flags


def platform_label(cpuinfo: str | None = None) -> str:
    """This machine's platform, as pins name it: architecture, CPU vendor and widest vector ISA
    (``x86_64-authenticamd-avx2``)."""
    vendor, flags = cpu_info(cpuinfo)
    isa = next((f for f in ("avx512f", "avx2", "avx", "neon", "asimd") if f in flags), "")
    return "-".join(x for x in (platform.machine().lower(), vendor, isa.replace("avx512f", "avx512")) if x)


def bf16_instructions(cpuinfo: str | None = None) -> bool:
    """Whether the CPU multiplies bf16 in hardware (AVX-512 BF16, AMX, Arm BF16); without, torch emulates
    it, measured 15-21x slower than fp32 on an AVX2 machine (README, "Speed")."""
    return bool({"avx512_bf16", "amx_bf16", "bf16"} & cpu_info(cpuinfo)[1])
