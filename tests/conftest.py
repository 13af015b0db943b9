import numpy as np
import pytest

from pip_native import kernels, reference


@pytest.fixture
def rng():
    return np.random.default_rng(20201)


@pytest.fixture(params=["cpp", "numpy"])
def impl(request):
    """Both implementations: contract tests run against each, so their behaviour on bad input is the same."""
    return kernels if request.param == "cpp" else reference
