import pytest
import torch


@pytest.fixture(autouse=True)
def _seed_and_single_thread():
    """Fixed global seed; one intra-op thread (the small tensors of the tests run
    fastest on one, and a shared 2-core machine is not oversubscribed)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    yield
    torch.set_num_threads(threads)
