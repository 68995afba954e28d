"""One real `towline serve` process for the whole suite (the binary named by
$TOWLINE_BIN, as the Rust test that runs this suite sets it)."""

import pytest

import towline


@pytest.fixture(scope="session")
def server():
    with towline.launch() as s:
        yield s
