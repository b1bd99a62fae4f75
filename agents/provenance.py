"""Where a result was taken: the CPU and the versions of the packages it depends on.

Every command that records a run, a policy file or a timing names its machine through
``cpu_model`` (virtual machines often report only "AMD EPYC", so the family and model numbers
and AVX-512 are added) and its software through ``versions`` / ``policy_versions``."""

from __future__ import annotations

import datetime
import platform
from importlib.metadata import PackageNotFoundError, version

__all__ = ["cpu_model", "versions", "policy_versions", "utc_now"]

#: The packages a training run records (``meta.json``).
RUN_PACKAGES = ("numpy", "numba", "torch", "stable-baselines3", "gymnasium", "scipy", "cpa-gym")
#: The packages a safe-format policy file records (``policy.json``).
POLICY_PACKAGES = ("stable-baselines3", "torch", "numpy", "gymnasium")


def _dist_versions(dists) -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for dist in dists:
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = None
    return out


def versions() -> dict:
    """Versions of Python and the packages a run depends on."""
    return {"python": platform.python_version(), **_dist_versions(RUN_PACKAGES)}


def policy_versions() -> dict:
    """Versions of the packages that wrote a safe-format policy file."""
    return _dist_versions(POLICY_PACKAGES)


def cpu_model() -> str:
    """The CPU's model name, with its family and model numbers and whether it has AVX-512
    (virtual machines often report only "AMD EPYC", which spans Zen 1 to Zen 4)."""
    fields = {}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if not line.strip():
                    break  # the first processor is enough
                k, _, v = line.partition(":")
                fields[k.strip().lower()] = v.strip()
    except OSError:
        return platform.processor() or platform.machine()
    name = fields.get("model name") or platform.processor() or platform.machine()
    extra = []
    if "cpu family" in fields and "model" in fields:
        extra.append(f"family {fields['cpu family']} model {fields['model']}")
    if "flags" in fields:
        extra.append("AVX-512" if "avx512f" in fields["flags"].split() else "no AVX-512")
    return f"{name} ({', '.join(extra)})" if extra else name


def utc_now() -> str:
    """The time now, UTC, to the second (ISO 8601): when a run started or finished."""
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
