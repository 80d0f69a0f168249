"""What a benchmark ran on: the CPU model and the vector extensions that set onnxruntime's speed.

Inference and the Python/NumPy stages around it do not scale alike between CPUs: on an AMD EPYC
of the first Zen generation (AVX2, no AVX-512) the shipped detectors took 2.6x the CPU time per
image of the machines of the earlier runs (168 against 64 ms), the rest of the build 1.8x (30.8
against 17.2 ms). A ratio of the two is only comparable between runs on the same kind of
machine, so the timing benchmarks record the machine with their figures (earlier result files
have no such record).
"""

from __future__ import annotations

import os
import platform


def describe() -> dict:
    """``{"cpu": model name, "family_model": "family/model", "cores": n, "avx2": bool, "avx512": bool}``
    (Linux ``/proc/cpuinfo``; elsewhere the platform's processor string and unknown extensions)."""
    model, flags = platform.processor() or platform.machine(), None
    fam: dict[str, str] = {}
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                key, _, val = line.partition(":")
                key = key.strip()
                if key == "model name" and model in ("", platform.machine(), platform.processor()):
                    model = val.strip()
                elif key in ("cpu family", "model") and key not in fam:
                    fam[key] = val.strip()
                elif key == "flags" and flags is None:
                    flags = set(val.split())
    except OSError:
        pass
    return {"cpu": model, "family_model": "/".join(fam.get(k, "?") for k in ("cpu family", "model")) if fam else None,
            "cores": os.cpu_count(),
            "avx2": None if flags is None else "avx2" in flags,
            "avx512": None if flags is None else any(f.startswith("avx512") for f in flags)}


if __name__ == "__main__":
    print(describe())
