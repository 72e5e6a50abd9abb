import subprocess
from pathlib import Path
from typing import Any

__version__ = "0.1.0"


def _git(*args: str, cwd: Path) -> str | None:
    try:
        done = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def code_version() -> dict[str, Any]:
    """
    The code a result was produced with, for the result files: the package version and, when the package is run from
    its own git checkout, the commit and whether tracked files had uncommitted changes (None for both otherwise, e.g.
    an installed wheel, even inside another repository).
    """
    root = Path(__file__).resolve().parents[1]
    top = _git("rev-parse", "--show-toplevel", cwd=root)
    if top is None or Path(top).resolve() != root:
        return {"version": __version__, "commit": None, "dirty": None}
    status = _git("status", "--porcelain", "--untracked-files=no", cwd=root)
    return {
        "version": __version__,
        "commit": _git("rev-parse", "HEAD", cwd=root),
        "dirty": None if status is None else bool(status),
    }
