"""The wheel ships assets/ and tasks/, and a non-editable install finds them."""

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(ROOT)],
        check=True,
    )
    (whl,) = out.glob("mjmarl-*.whl")
    return whl


def test_wheel_contains_data(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    assets = sorted(p.name for p in (ROOT / "assets").glob("*.xml"))
    presets = sorted(p.name for p in (ROOT / "tasks").glob("*.toml"))
    for a in assets:
        assert f"mjmarl/_data/assets/{a}" in names
    for p in presets:
        assert f"mjmarl/_data/tasks/{p}" in names


def test_non_editable_install_finds_data(wheel, tmp_path):
    site = tmp_path / "site"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--no-deps",
            "-q",
            "--target",
            str(site),
            str(wheel),
        ],
        check=True,
    )
    code = (
        "import mjmarl, pathlib; "
        f"assert pathlib.Path(mjmarl.__file__).is_relative_to(pathlib.Path(r'{site}')); "
        "from mjmarl.util.paths import assets_dir; print(assets_dir()); "
        "print(len(mjmarl.list_tasks())); mjmarl.make_batch('picking-4ag', 2)"
    )
    env = {"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin", "MUJOCO_GL": "egl"}
    res = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert res.returncode == 0, res.stderr
    lines = res.stdout.split()
    assert lines[0].startswith(str(site)) and "_data" in lines[0]
    assert int(lines[1]) == len(list((ROOT / "tasks").glob("*.toml")))
