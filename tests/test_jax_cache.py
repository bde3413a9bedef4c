"""The persistent compilation cache of dspolicy._jax: where it lives, when it is off, and that it changes nothing.

Each check of the cache itself runs a fresh interpreter, since the cache is set up when dspolicy is imported.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from dspolicy._jax import CACHE_ENV, _private_dir, cache_dir

#: a small fit in a fresh process: prints the cache directory, the cache hits, and the fitted matrices' bytes
FIT = """
from jax import monitoring
events = []
monitoring.register_event_listener(lambda name, **kw: events.append(name))
from dspolicy import StableDS
from dspolicy._jax import CACHE_DIR
from dspolicy.data import make_synthetic
m = StableDS(2, max_iter=20, n_restarts=1).fit(make_synthetic(n_demos=2, n_steps=40, d=2, seed=0))
print(CACHE_DIR, events.count("/jax/compilation_cache/cache_hits"), m.A_.tobytes().hex())
"""


def _fit(env):
    env = {**{k: v for k, v in os.environ.items() if k not in (CACHE_ENV, "JAX_COMPILATION_CACHE_DIR")}, **env}
    out = subprocess.run([sys.executable, "-c", FIT], env=env, capture_output=True, text=True, check=True)
    where, hits, A = out.stdout.split()
    return where, int(hits), A


@pytest.mark.parametrize("env, expected", [
    ({CACHE_ENV: "off"}, None), ({CACHE_ENV: ""}, None), ({CACHE_ENV: "0"}, None),
    ({CACHE_ENV: "/some/where"}, "/some/where"),
    ({"JAX_COMPILATION_CACHE_DIR": "/jax/own"}, None),  # the user's own JAX setting is left as it is
    ({"XDG_CACHE_HOME": "/xdg"}, os.path.join("/xdg", "dspolicy", "jax")),
    ({"HOME": "/home/u"}, os.path.join(os.path.expanduser("~"), ".cache", "dspolicy", "jax")),
])
def test_cache_dir_rules(env, expected):
    assert cache_dir(env) == expected


def test_a_directory_that_others_may_write_to_is_not_used(tmp_path):
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    assert not _private_dir(str(shared))
    fresh = tmp_path / "a" / "b"
    assert _private_dir(str(fresh)) and (fresh.stat().st_mode & 0o777) == 0o700


@pytest.mark.slow  # a fresh interpreter importing JAX
def test_a_cache_directory_asked_for_by_name_and_refused_is_a_warning_not_silence(tmp_path):
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    env = {**os.environ, CACHE_ENV: str(shared)}
    out = subprocess.run([sys.executable, "-c", "from dspolicy._jax import CACHE_DIR; print(CACHE_DIR)"], env=env,
                         capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["None"]
    assert f"{CACHE_ENV}={shared}: not used, the JAX compilation cache is off" in out.stderr
    assert not os.listdir(shared)


@pytest.mark.slow  # three fresh interpreters, each importing JAX and compiling a small fit
def test_a_second_process_reads_the_first_ones_programs_and_gets_the_same_model(tmp_path):
    cache = tmp_path / "cache"
    first = _fit({CACHE_ENV: str(cache)})
    assert first[:2] == (str(cache), 0) and os.listdir(cache)  # compiled and kept
    second = _fit({CACHE_ENV: str(cache)})
    assert second[1] >= 1 and second[2] == first[2]  # read back, bit for bit the same fit
    off = _fit({CACHE_ENV: "off"})
    assert off[:2] == ("None", 0) and off[2] == first[2]
