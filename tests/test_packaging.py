"""conf/ and the MJCF assets are found by an editable install and by a wheel install alike."""
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_checkout_conf_dir():
    from gpsexp.paths import conf_dir

    assert (conf_dir() / "config.yaml").is_file()
    assert {p.stem for p in (conf_dir() / "task").glob("*.yaml")} >= {"peg2d", "peg3d", "octopus", "swimmer"}


def test_wheel_contains_conf_and_assets_and_finds_them(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "--no-build-isolation",
                    "-w", str(tmp_path), "-q"], check=True, capture_output=True, timeout=300)
    wheel = next(tmp_path.glob("gpsexp-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    for f in ("gpsexp/conf/config.yaml", "gpsexp/conf/task/peg2d.yaml", "gpsexp/conf/preset/gmm5.yaml",
              "gpsexp/schema/algos.py", "gpsexp/tasks/assets/peg2d.xml"):
        assert f in names, f
    target = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(target)
    out = subprocess.run([sys.executable, "-c", "from gpsexp.paths import conf_dir; print(conf_dir())"],
                         cwd=tmp_path, env={"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"},
                         capture_output=True, text=True, check=True).stdout.strip()
    assert Path(out) == target / "gpsexp" / "conf"
