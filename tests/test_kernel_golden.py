"""The control step reproduces, bit for bit, the outputs recorded before the kernel was split.

``tests/data/kernel_golden.json`` was written by ``tests/kernel_golden.py --write`` on the
code of main before issue 14's split of the kernel into task functions. Every host (the
agent's floats, the team's numpy columns, the compiled team when numba is installed) must
give the same bytes on every case: a reorganisation of the text must not change one bit.
"""

import json

import pytest
from kernel_golden import DATA, digests, hosts, param_sets


@pytest.fixture(scope="module")
def recorded():
    return json.loads(DATA.read_text())


def test_golden_covers_every_host_and_parameter_set(recorded):
    keys = {f"{k}/{h}" for k in param_sets() for h in ("one", "team", "jit")}
    assert keys == set(recorded)


@pytest.mark.parametrize("host", hosts())
def test_control_step_reproduces_the_recorded_bytes(host, recorded):
    got = digests((host,))
    differs = sorted(k for k, v in got.items() if recorded[k] != v)
    assert differs == [], f"{len(differs)} of {len(got)} parameter sets changed: {differs[:6]}"
