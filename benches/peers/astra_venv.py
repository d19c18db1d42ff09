"""The venv the ASTRA peer scripts share: `ensure_astra()` returns when astra-toolbox and numpy
import, and otherwise re-runs the calling script inside $ASTRA_VENV (default
/tmp/tomocal-astra-venv), creating it and installing both from PyPI first."""
import os
import subprocess
import sys

VENV = os.environ.get("ASTRA_VENV", "/tmp/tomocal-astra-venv")


def ensure_astra():
    """Returns if astra and numpy import here; else re-runs this script in the venv."""
    try:
        import astra  # noqa: F401
        import numpy  # noqa: F401
        return
    except ImportError:
        pass
    py = os.path.join(VENV, "bin", "python")
    if os.path.abspath(sys.executable) == os.path.abspath(py):
        sys.exit("astra-toolbox is not importable in " + VENV)
    if not os.path.exists(py):
        subprocess.check_call([sys.executable, "-m", "venv", VENV])
    subprocess.check_call([py, "-m", "pip", "install", "-q", "astra-toolbox", "numpy"])
    os.execv(py, [py] + sys.argv)
