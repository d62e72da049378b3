"""The numba disk cache cannot outlive a source change (auv_env.jit): an edit to an inlined kernel in
one file reaches its compiled callers in other files, in a temporary copy of the package."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import auv_env
from auv_env import jit

ROOT = Path(auv_env.__file__).resolve().parent.parent

# rkmk4_step (dynamics/rigid_body.py) inlines coad_t (lie/kernels.py) in every stage
SCRIPT = """
import numpy as np, auv_env
assert auv_env.__file__.startswith({root!r}), auv_env.__file__
from auv_env.dynamics import VehicleParams, rkmk4_step
pose = np.broadcast_to(np.eye(4), (2, 4, 4)).copy()
twist = np.array([[0.3, -0.2, 0.1, 1.0, 0.5, -0.4], [0.0, 0.4, 0.2, -0.3, 0.2, 0.1]])
p, t = rkmk4_step(pose, twist, np.zeros((2, 6)), VehicleParams.paper(), 0.1, substeps=5)
print(repr(float(t.sum())))
"""


def run(root: Path) -> str:
    env = {"PYTHONPATH": str(root), "NUMBA_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT.format(root=str(root))],
        env=env,
        capture_output=True,
        text=True,
        cwd=root,
    )
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


@pytest.mark.slow
def test_editing_an_inlined_kernel_recompiles_its_callers(tmp_path):
    for package in ("auv_env", "baselines"):
        shutil.copytree(ROOT / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__"))
    first = run(tmp_path)
    assert list((tmp_path / "auv_env" / "dynamics" / "__pycache__").glob("*.nbi")), "nothing was cached"
    assert run(tmp_path) == first  # from the cache
    kernels = tmp_path / "auv_env" / "lie" / "kernels.py"
    text = kernels.read_text()
    body = '    """Co-adjoint ``ad(xi)^T mu = (mu_w x Omega + mu_v x v, mu_v x Omega)`` of tuples."""\n'
    assert body in text
    kernels.write_text(text.replace(body, body + "    return (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)\n"))
    edited = run(tmp_path)
    assert edited != first  # numba alone would have kept the cached rkmk4_step here


def test_the_stamp_covers_every_module_with_compiled_code():
    sources = {p.relative_to(ROOT).as_posix() for p in jit.kernel_sources()}
    for module in (
        "auv_env/jit.py",
        "auv_env/lie/kernels.py",
        "auv_env/dynamics/rigid_body.py",
        "baselines/consensus.py",
    ):
        assert module in sources
    assert all(p.suffix == ".py" for p in jit.kernel_sources())


def test_other_packages_keep_numba_s_own_cache_locators(tmp_path):
    from numba.core import caching

    def outside():  # a function outside auv_env and baselines
        return 1

    assert jit.KernelCacheLocator.from_function(outside, str(tmp_path / "elsewhere.py")) is None
    names = [c.__name__ for c in caching.CacheImpl._locator_classes]
    assert "InTreeCacheLocator" in names and names.index("KernelCacheLocator") < names.index(
        "InTreeCacheLocator"
    )


def test_on_disk_tells_whether_a_call_will_compile():
    import numpy as np

    from auv_env.dynamics import VehicleParams, rkmk4_step
    from auv_env.dynamics.rigid_body import _advance_range

    rkmk4_step(np.eye(4)[None], np.zeros((1, 6)), np.zeros((1, 6)), VehicleParams.paper(), 0.1)
    assert jit.on_disk(_advance_range)  # compiled in this process
    assert not jit.on_disk(object())  # not a cached kernel: assume a compile
