"""A run's identity: the hash of its resolved config (:func:`config_hash`), and what makes two configs two runs.

The resolved config is what :func:`dspolicy.improve.schema.validate_config` returns; keys added to the schema
after runs were made are left out of the hash while they hold the value that means "as before", so those runs
still resume.
"""

from __future__ import annotations

import hashlib
import json

__all__ = ["config_hash", "config_differences", "RESULT_FREE"]

#: the sections of a config that change no result: left out of the hash (a run resumes with other limits or
#: another scheduler)
RESULT_FREE = ("limits", "run")


def config_hash(cfg):
    """SHA-256 of what decides a run's result: the resolved config without ``optimizer.updates``, ``limits`` and
    ``run`` (:data:`RESULT_FREE`).

    A run may be resumed with more updates, other limits or another
    scheduler; anything else that differs is another run.
    """
    fixed = {k: v for k, v in cfg.items() if k not in RESULT_FREE}
    fixed["optimizer"] = {k: v for k, v in fixed["optimizer"].items() if k != "updates"}
    if fixed["model"].get("max_speed", 0) is None:  # no speed limit: the hash of the configs before it existed
        fixed["model"] = {k: v for k, v in fixed["model"].items() if k != "max_speed"}
    if fixed.get("task", {}).get("rollouts", "model") == "model":  # the model's rollouts: as before task.rollouts
        fixed["task"] = {k: v for k, v in fixed["task"].items() if k not in ("rollouts", "arm")}
    elif (fixed.get("task", {}).get("arm") or {}).get("plane", 0) is None:  # a 3-D task: as before task.arm.plane
        fixed["task"] = {**fixed["task"], "arm": {k: v for k, v in fixed["task"]["arm"].items() if k != "plane"}}
    text = json.dumps(fixed, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def config_differences(old, new):
    """What makes two resolved configs different runs (:func:`config_hash`), ``["task.n_steps: 300 -> 400", ...]``.

    Keys are dotted paths; ``limits``, ``run`` and ``optimizer.updates`` are left out, as in the hash.
    """
    def flat(doc, prefix=""):
        if not isinstance(doc, dict):
            return {prefix[:-1]: doc}
        out = {}
        for k, v in doc.items():
            out.update(flat(v, f"{prefix}{k}."))
        return out

    a, b = flat(old), flat(new)
    for doc in (a, b):  # as in the hash: no speed limit is the same as a config from before model.max_speed
        if doc.get("model.max_speed", 0) is None:
            del doc["model.max_speed"]
        if doc.get("task.rollouts", "model") == "model":
            for k in [k for k in doc if k == "task.rollouts" or k == "task.arm" or k.startswith("task.arm.")]:
                del doc[k]
        if doc.get("task.arm.plane", 0) is None:
            del doc["task.arm.plane"]
    keys = sorted(k for k in set(a) | set(b) if not (k.split(".")[0] in RESULT_FREE or k == "optimizer.updates"))
    missing = object()

    def show(v):
        return "unset" if v is missing or v is None else json.dumps(v)

    return [f"{k}: {show(a.get(k, missing))} -> {show(b.get(k, missing))}" for k in keys
            if a.get(k, missing) != b.get(k, missing)]
