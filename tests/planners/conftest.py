import pytest
import torch


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    # the planner tests' models are tiny: handing their ops to a second thread costs more than
    # it saves
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
