"""Shared test set-up: every test gets its own empty hmbench cache."""

import pytest


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("HMBENCH_CACHE_DIR", str(tmp_path_factory.mktemp("hmbench-cache")))


@pytest.fixture
def one_torch_thread():
    """One torch intra-op thread: on a shared 2-core machine two threads are many times slower.

    Modules that train or run networks use it with
    ``pytestmark = pytest.mark.usefixtures("one_torch_thread")``.
    """
    import torch  # here, not at the top: most tests never need torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
