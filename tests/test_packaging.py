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
    assert "edm_sfm/py.typed" in names  # the public API is typed


def test_the_public_api_names_the_whole_jobs_and_their_options():
    import edm_sfm

    for name in edm_sfm.__all__:
        assert getattr(edm_sfm, name) is not None, name
    from edm_sfm.dense.pipeline import DenseOptions, dense_reconstruct
    from edm_sfm.sfm.pipeline import ReconstructOptions, reconstruct

    assert edm_sfm.reconstruct is reconstruct and edm_sfm.ReconstructOptions is ReconstructOptions
    assert edm_sfm.dense_reconstruct is dense_reconstruct and edm_sfm.DenseOptions is DenseOptions
