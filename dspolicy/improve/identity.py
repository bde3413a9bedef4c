"""A run's identity: the hash of its resolved config (:func:`config_hash`), and what makes two configs two runs.

The resolved config is what :func:`dspolicy.improve.schema.validate_config` returns; keys added to the schema
after runs were made are left out of the hash while they hold the value that means "as before", so those runs
still resume.
"""

from __future__ import annotations

import hashlib
import json

__all__ = ["config_hash", "config_differences", "result_view", "RESULT_FREE"]

#: the sections of a config that change no result: left out of the hash (a run resumes with other limits or
#: another scheduler)
RESULT_FREE = ("limits", "run")


def result_view(cfg):
    """The part of a resolved config that decides a run's result: without :data:`RESULT_FREE` and
    ``optimizer.updates``, and without the keys that still hold the value meaning "as before they existed"
    (``model.max_speed = None``; ``model.lyapunov = "identity"``; ``model.max_samples = None``; ``model.max_components = 10``; ``task.rollouts`` and ``task.arm`` with the model's rollouts; ``task.arm.plane =
    None``, a 3-D task).  The one home of these rules: :func:`config_hash` and :func:`config_differences` use it.
    """
    fixed = {k: v for k, v in cfg.items() if k not in RESULT_FREE}
    if "optimizer" in fixed:
        fixed["optimizer"] = {k: v for k, v in fixed["optimizer"].items() if k != "updates"}
    model = fixed.get("model") or {}
    drop = {k for k, v in (("max_speed", None), ("lyapunov", "identity"), ("max_samples", None), ("max_components", 10))
            if k in model and model[k] == v}
    if drop:  # no speed limit, the identity Lyapunov function, all samples, BIC up to 10: as before they existed
        fixed["model"] = {k: v for k, v in model.items() if k not in drop}
    task = fixed.get("task") or {}
    if task.get("rollouts", "model") == "model":  # the model's rollouts: as before task.rollouts
        fixed["task"] = {k: v for k, v in task.items() if k not in ("rollouts", "arm")}
    elif (task.get("arm") or {}).get("plane", 0) is None:  # a 3-D task: as before task.arm.plane
        fixed["task"] = {**task, "arm": {k: v for k, v in task["arm"].items() if k != "plane"}}
    return fixed


def config_hash(cfg):
    """SHA-256 of what decides a run's result, :func:`result_view` of the resolved config.

    A run may be resumed with more updates, other limits or another
    scheduler; anything else that differs is another run.
    """
    text = json.dumps(result_view(cfg), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def config_differences(old, new):
    """What makes two resolved configs different runs (:func:`config_hash`), ``["task.n_steps: 300 -> 400", ...]``.

    Keys are dotted paths of :func:`result_view`.
    """
    def flat(doc, prefix=""):
        if not isinstance(doc, dict):
            return {prefix[:-1]: doc}
        out = {}
        for k, v in doc.items():
            out.update(flat(v, f"{prefix}{k}."))
        return out

    a, b = flat(result_view(old)), flat(result_view(new))
    missing = object()

    def show(v):
        return "unset" if v is missing or v is None else json.dumps(v)

    return [f"{k}: {show(a.get(k, missing))} -> {show(b.get(k, missing))}" for k in sorted(set(a) | set(b))
            if a.get(k, missing) != b.get(k, missing)]
