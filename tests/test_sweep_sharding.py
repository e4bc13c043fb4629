"""Sharding over devices: two forced CPU devices give the numbers of one.

``--xla_force_host_platform_device_count`` must be set before JAX starts, so the two-device run
happens in a subprocess; this process' JAX configuration is left alone.  Two CPU devices raise XLA's
CPU pool to two threads whatever PJRT_NPROC says (the pool has at least one thread per device), so
jaxlib 0.10's LAPACK deadlock (docs/troubleshooting.md) is not ruled out by the setting here.  It
is avoided by size: the sweep's only LAPACK calls (in its lowered program: QR of 18x9 matrices and
triangular solves, 2 points per device) are far below the batch x cost of 200,000 from which a
kernel fans out over the pool and waits on it.
"""

import os
import pathlib
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from stance_jax import sweep as sw
from sweep_cases import failing_sweep

TESTS = pathlib.Path(__file__).resolve().parent

SCRIPT = textwrap.dedent("""
    import sys
    import jax
    sys.path.insert(0, sys.argv[2])
    import stance_jax  # noqa: F401  (float64)
    from stance_jax.sweep import sweep
    from sweep_cases import FAILING, FAILING_CONDITIONS
    assert jax.device_count() == 2, jax.devices()
    # chunks of 4 points, 2 per device: the per-device batch of the one-device run (chunks of 2)
    ds = sweep({"condition": FAILING_CONDITIONS}, **(FAILING | {"chunk_size": 4}), path=sys.argv[1])
    assert ds.attrs["devices"] == 2
""")


@pytest.mark.slow
def test_two_devices_give_the_numbers_of_one(tmp_path):
    path = tmp_path / "two_devices.nc"
    # this process' XLA flags as well (tests/conftest.py): the same compiler, the same round-off
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2"
    env = dict(os.environ, XLA_FLAGS=flags.strip(), JAX_PLATFORMS="cpu")
    run = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(path), str(TESTS)],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    two, one = sw.load(path), failing_sweep()
    assert one.attrs["devices"] == 1 and two.attrs["devices"] == 2
    # the same points, the same failure (stiffness-only runs out of steps on either layout)
    assert two.ok.values.tolist() == one.ok.values.tolist() == [True, False, True, True]
    for name in sorted(one.data_vars, key=lambda n: n != "num_steps"):
        a, b = np.asarray(two[name].values), np.asarray(one[name].values)
        if a.dtype == bool or name == "num_steps":
            np.testing.assert_array_equal(a, b, err_msg=name)
        else:
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15, equal_nan=True, err_msg=name)
