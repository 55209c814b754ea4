import pytest

from tennislab.control.policy import Controller


@pytest.fixture(scope="module")
def tiny(tiny_checkpoint):
    """The untrained end-to-end controller of `tiny_checkpoint`, loaded."""
    return Controller.load(tiny_checkpoint)
