import numpy as np
import pytest
import warp as wp

wp.config.log_level = wp.LOG_WARNING


def pytest_addoption(parser):
    parser.addoption("--device", action="append", default=None,
                     help="device(s) to test on (cpu, cuda:0); default: cpu and cuda:0 if present")


def _devices(config):
    chosen = config.getoption("--device")
    if chosen:
        return chosen
    wp.init()
    return ["cpu"] + (["cuda:0"] if wp.is_cuda_available() else [])


def pytest_generate_tests(metafunc):
    if "device" in metafunc.fixturenames:
        metafunc.parametrize("device", _devices(metafunc.config))
    if "module_device" in metafunc.fixturenames:
        # for module-scoped fixtures that run once per device
        metafunc.parametrize("module_device", _devices(metafunc.config), scope="module")


@pytest.fixture
def rng():
    return np.random.default_rng(20261214)


def random_disks(rng, count, box, r_min, r_max):
    """Non-overlapping polydisperse disks in [0, box]^2 by random sequential addition."""
    position, radius = [], []
    tries = 0
    while len(radius) < count:
        tries += 1
        assert tries < 200 * count, "box too small for the requested disks"
        r = rng.uniform(r_min, r_max)
        x = rng.uniform(r, box - r, size=2)
        if radius:
            d = np.linalg.norm(np.asarray(position) - x, axis=1)
            if np.any(d < np.asarray(radius) + r):
                continue
        position.append(x)
        radius.append(r)
    return np.asarray(position), np.asarray(radius)
