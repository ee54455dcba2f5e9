"""No tick of the default session compiles a kernel or loads one from numba's cache.

A kernel's first call in a process compiles it or loads its cache (~0.07-0.1 s each, seconds
without a cache), so `Session` and the renderer call the tick's kernels at construction. The
check runs in a fresh interpreter: in this one, earlier tests have called the kernels already.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_SCRIPT = """
import json
from numba.core import dispatcher
from teleop.config import Config
from teleop.session import Session

session = Session(Config())
calls = []
original = dispatcher._DispatcherBase._compile_for_args

def counted(self, *args, **kwargs):
    calls.append(self.py_func.__qualname__)
    return original(self, *args, **kwargs)

dispatcher._DispatcherBase._compile_for_args = counted
in_contact = 0
for _ in range(2000):  # the approach, the contact onset and the press
    in_contact += session.step(session.dt_s).contact.in_contact
session.close()
print(json.dumps({"compiled_in_ticks": calls, "in_contact": in_contact}))
"""


def test_the_default_session_compiles_nothing_inside_a_tick() -> None:
    done = subprocess.run(
        [sys.executable, "-c", _SCRIPT],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["in_contact"] > 100  # the ticks reached the contact kernels' paths
    assert result["compiled_in_ticks"] == []
