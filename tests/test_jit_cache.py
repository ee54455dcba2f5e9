"""A cached kernel that calls a kernel of another file sees that file's edits (scene/jit.py).

numba keys a kernel's cache on its own file and bytecode only; `kernel` adds the files of the
kernels it calls. Fresh interpreters, as a developer's runs are: the first compiles and
caches, the second must load that cache, the third runs after an edit to the callee's file.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_INNER = """
from scene.jit import kernel

@kernel
def inner(x: float) -> float:
    return x + {step}
"""

_OUTER = """
from scene.jit import kernel
from inner_kernel import inner

@kernel
def outer(x: float) -> float:
    return 2.0 * inner(x)
"""

_RUN = """
import json
from outer_kernel import outer
print(json.dumps({"value": outer(1.0), "hits": sum(outer.stats.cache_hits.values())}))
"""


def _run(where: Path) -> dict[str, float]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(where)])}
    env.pop("NUMBA_CACHE_DIR", None)  # beside the sources, as the project's kernels
    done = subprocess.run(
        [sys.executable, "-c", _RUN],
        cwd=where,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    result: dict[str, float] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def test_an_edit_to_a_called_kernel_reaches_the_cached_caller(tmp_path: Path) -> None:
    (tmp_path / "inner_kernel.py").write_text(_INNER.format(step="1.0"))
    (tmp_path / "outer_kernel.py").write_text(_OUTER)
    assert _run(tmp_path) == {"value": 4.0, "hits": 0}  # compiled and cached
    assert _run(tmp_path) == {"value": 4.0, "hits": 1}  # the cache's key is stable
    (tmp_path / "inner_kernel.py").write_text(_INNER.format(step="2.0"))
    assert _run(tmp_path)["value"] == 6.0  # numba alone answers 4.0 from the cache
