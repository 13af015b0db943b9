from pathlib import Path

import numpy as np
import pytest

import pip_native
from pip_native import kernels, reference


def pytest_addoption(parser):
    parser.addoption(
        "--sanitized-build",
        default=None,
        help="fail unless pip_native is imported from this directory (tools/sanitize.sh)",
    )


def pytest_configure(config):
    where = config.getoption("--sanitized-build")
    if where is not None:
        here = Path(pip_native.__file__).resolve()
        if Path(where).resolve() not in here.parents:
            raise pytest.UsageError(f"pip_native was imported from {here}, not from the sanitized build in {where}")


def pytest_report_header(config):
    return f"pip_native {pip_native.__version__} from {Path(pip_native.__file__).parent}"


@pytest.fixture(scope="session")
def ds_path(tmp_path_factory):
    """A small preprocessed dataset (25 s of synthetic highway traffic, both grids), built once per session and
    shared by the training, evaluation and pretrained-weights tests: read it, never write into it."""
    from pip_native.data import preprocess
    from pip_native.data.synthetic import highway_tracks

    out = tmp_path_factory.mktemp("ds") / "ds"
    preprocess(highway_tracks(25_000, seed=3), out, progress=False)
    return out


@pytest.fixture
def one_torch_thread():
    """One torch thread: on a shared two-core machine two threads wait on each other whenever the other core is
    busy, which makes small training and inference steps several times slower."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture
def rng():
    return np.random.default_rng(20201)


@pytest.fixture(params=["cpp", "numpy"])
def impl(request):
    """Both implementations: contract tests run against each, so their behaviour on bad input is the same."""
    return kernels if request.param == "cpp" else reference
