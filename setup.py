"""Ships the top-level ``conf/`` tree inside the wheel as ``gpsexp/conf`` (see gpsexp/paths.py)."""
import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py


class BuildPyWithConf(build_py):
    def run(self):
        super().run()
        src = Path(__file__).parent / "conf"
        if src.is_dir() and not getattr(self, "editable_mode", False):
            dst = Path(self.build_lib) / "gpsexp" / "conf"
            if dst.exists():
                shutil.rmtree(dst)
            shutil.copytree(src, dst)


setup(cmdclass={"build_py": BuildPyWithConf})
