"""Shared fixtures: the bundled synthetic sample, rendered once per test session."""

import pytest

from edm_sfm.data.sample import make_sample


@pytest.fixture(scope="session")
def sample(tmp_path_factory):
    """The bundled sample (10 panoramas, 1024x512, GT poses): ``make_sample``'s summary dict."""
    return make_sample(tmp_path_factory.mktemp("sample"))
