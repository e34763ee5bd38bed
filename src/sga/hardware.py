"""What the machine's processors support, for choices of inference dtype."""

from __future__ import annotations

import platform
from pathlib import Path

import torch

# CPU flags (Linux /proc/cpuinfo) under which oneDNN runs bf16 GEMMs natively
BF16_CPU_FLAGS = ("avx512_bf16", "amx_bf16")


def cpu_flags() -> set[str]:
    """The CPU's feature flags (empty where /proc/cpuinfo is not readable)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def bf16_support(device: torch.device | str = "cpu") -> tuple[bool, str]:
    """Whether bf16 matrix products are native on `device`, and why.

    On CPU bf16 pays off only with AVX512-BF16 or AMX (measured: 2-4x faster
    with AMX, 5x slower without on an AMD EPYC); on CUDA, from compute
    capability 8.0 (Ampere) on, below which torch only emulates it.
    """
    device = torch.device(device)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            return False, "CUDA device (none available)"
        major, _ = torch.cuda.get_device_capability(device)
        ok = major >= 8  # Ampere and later: native bf16 tensor cores
        name = torch.cuda.get_device_name(device)
        return ok, f"GPU {name}" + ("" if ok else " (bf16 only emulated before sm_80)")
    found = sorted(cpu_flags() & set(BF16_CPU_FLAGS))
    if found:
        return True, f"CPU with {', '.join(found)}"
    cpu = platform.processor() or platform.machine()
    return False, f"CPU ({cpu}) without {' or '.join(BF16_CPU_FLAGS)}"
