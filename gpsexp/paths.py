"""Where the Hydra config tree lives: inside the installed package (wheel) or the checkout."""
from __future__ import annotations

from pathlib import Path

_PKG = Path(__file__).resolve().parent


def conf_dir() -> Path:
    """``gpsexp/conf`` in a wheel install, else the checkout's top-level ``conf/``."""
    for cand in (_PKG / "conf", _PKG.parent / "conf"):
        if (cand / "config.yaml").is_file():
            return cand
    raise FileNotFoundError(
        f"gpsexp config tree not found (looked in {_PKG / 'conf'} and {_PKG.parent / 'conf'})"
    )
