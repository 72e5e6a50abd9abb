"""code_version(): the commit a result file names is the package's own checkout's, never another repository's."""

import shutil
import subprocess
from pathlib import Path

import sb3_dualsmc.version

GIT = ["git", "-c", "user.name=t", "-c", "user.email=t@t", "-c", "commit.gpgsign=false"]


def _load(path: Path):
    """version.py imported from ``path`` (as if the package lived there)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"version_{abs(hash(path))}", path)
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    return module


def test_a_checkout_gives_its_commit_and_whether_tracked_files_changed(tmp_path: Path) -> None:
    repo = tmp_path / "repo"
    (repo / "pkg").mkdir(parents=True)
    shutil.copy(sb3_dualsmc.version.__file__, repo / "pkg" / "version.py")
    subprocess.run([*GIT, "init", "-q"], cwd=repo, check=True)
    subprocess.run([*GIT, "add", "."], cwd=repo, check=True)
    subprocess.run([*GIT, "commit", "-qm", "x"], cwd=repo, check=True)
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True, check=True).stdout.strip()
    module = _load(repo / "pkg" / "version.py")
    assert module.code_version() == {"version": module.__version__, "commit": head, "dirty": False}
    (repo / "pkg" / "version.py").write_text((repo / "pkg" / "version.py").read_text() + "\n# changed\n")
    assert module.code_version()["dirty"] is True


def test_a_package_inside_another_repository_names_no_commit(tmp_path: Path) -> None:
    # e.g. installed into a virtual environment that lives inside the user's own project
    repo = tmp_path / "project"
    (repo / "venv" / "pkg").mkdir(parents=True)
    shutil.copy(sb3_dualsmc.version.__file__, repo / "venv" / "pkg" / "version.py")
    subprocess.run([*GIT, "init", "-q"], cwd=repo, check=True)
    module = _load(repo / "venv" / "pkg" / "version.py")
    assert module.code_version() == {"version": module.__version__, "commit": None, "dirty": None}
