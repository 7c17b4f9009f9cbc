"""An installed wheel, not only the editable checkout, carries what the package reads at run time."""

import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_wheel_holds_the_shipped_weights_and_textures(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                    str(tmp_path), str(ROOT)], check=True, capture_output=True)
    (wheel,) = tmp_path.glob("edm_sfm-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for shipped in (ROOT / "edm_sfm" / "matching" / "edm" / "weights").iterdir():
        assert f"edm_sfm/matching/edm/weights/{shipped.name}" in names
    textures = [p.name for p in (ROOT / "edm_sfm" / "data" / "textures_cc0").iterdir()]
    assert textures and all(f"edm_sfm/data/textures_cc0/{name}" in names for name in textures)
    assert not any(name.startswith("tests/") for name in names)
