"""Shared fixtures: the bundled synthetic sample, rendered once per test session, and small copies of it."""

from pathlib import Path

import cv2
import pytest

from edm_sfm.data.sample import make_sample
from edm_sfm.images import scan_folder


@pytest.fixture(scope="session")
def sample(tmp_path_factory):
    """The bundled sample (10 panoramas, 1024x512, GT poses): ``make_sample``'s summary dict."""
    return make_sample(tmp_path_factory.mktemp("sample"))


def small_sample_copy(sample: dict, folder: Path, count: int, size: tuple[int, int] = (512, 256)) -> Path:
    """``folder`` holding the sample's first ``count`` panoramas resized to ``size`` (quick to match)."""
    folder.mkdir(parents=True, exist_ok=True)
    for info in scan_folder(sample["out_dir"] / "images")[:count]:
        cv2.imwrite(str(folder / info.name), cv2.resize(cv2.imread(str(info.path)), size, interpolation=cv2.INTER_AREA))
    return folder
