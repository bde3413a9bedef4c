"""Size limits: what a run may allocate and how long it may run, checked before any work.

Every size a user can type (a population, a number of starts, a horizon, a
duration) is turned into an estimate of the memory and the work it needs,
and the estimate is compared with a limit *before* anything is allocated.
A request above a limit is refused with a :class:`LimitError` that names
the field, the estimate and the limit, and says how to raise it.  The
defaults (docs/reliability.md, section "Bounded sizes"):

``MEMORY_BYTES`` = 4 GiB
    The largest estimated allocation of one run (the optimizer's population,
    the rollout batch, stored trajectories).  Raised by ``limits.memory_gib``
    in a task config, ``--max-memory GIB`` on the command line, or the
    ``max_memory`` keyword of the Python classes.
``ROLLOUT_STEPS`` = 1e10
    The integration steps of one improvement run, ``updates * (popsize + 1)
    * starts * n_steps`` (about an hour on one CPU core at 3 * 10^6 steps per
    second).  Raised by ``limits.rollout_steps`` or ``--max-steps``.
``SIM_STEPS`` = 1e6
    The 1 kHz control steps of one start of ``dspolicy simulate``
    (``duration / time_scale`` seconds of robot time: 1000 s; each step
    records about 200 bytes).  Raised by ``simulate --max-steps``.
"""

from __future__ import annotations

from .exceptions import DSPolicyError

__all__ = ["LimitError", "MEMORY_BYTES", "ROLLOUT_STEPS", "SIM_STEPS", "check_limit", "format_bytes"]

GIB = 2**30
MEMORY_BYTES = 4 * GIB
ROLLOUT_STEPS = 10**10
SIM_STEPS = 10**6


class LimitError(DSPolicyError):
    """A request whose estimated size exceeds a documented limit."""


def format_bytes(n):
    """``n`` bytes in the largest unit that keeps the number >= 1 (``'1.5 GiB'``)."""
    n = float(n)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.3g} {unit}" if unit != "B" else f"{n:.0f} B"
        n /= 1024
    return f"{n:.3g} EiB"  # pragma: no cover


def _as_float(x):
    """``float(x)``, with an integer too large for a float as ``inf`` (it is above every limit)."""
    try:
        return float(x)
    except OverflowError:
        return float("inf")


def check_limit(field, estimate, limit, *, kind="memory", how=""):
    """Refuse ``estimate`` above ``limit``.

    Parameters
    ----------
    field : str
        What the user set, as they would write it (``"optimizer.popsize"``).
    estimate, limit : float
        Bytes (``kind="memory"``) or a count (``kind="steps"``).
    kind : {"memory", "steps"}
    how : str
        How to raise the limit (``"limits.memory_gib or --max-memory"``).

    Raises
    ------
    LimitError
    """
    estimate, limit = _as_float(estimate), _as_float(limit)
    if not (estimate <= limit):  # NaN and inf are refused too
        if kind == "memory":
            size, lim = format_bytes(estimate), format_bytes(limit)
            what = "needs about"
        else:
            size, lim = f"{float(estimate):.3g} steps", f"{float(limit):.3g}"
            what = "asks for"
        raise LimitError(f"{field}: the run {what} {size}, above the limit of {lim}"
                         + (f"; raise it with {how}" if how else ""))
