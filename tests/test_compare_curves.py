"""benchmarks/compare_curves.py compares runs only on the same validation episodes."""

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from _results import load_result
from compare_curves import validation_episodes


def _records(*paths: str) -> dict[str, dict]:
    return {path: load_result(path) for path in paths}


def _run(tmp_path: Path, name: str, offset: int | None, episodes: int | None) -> str:
    point = {"env_steps": 5000, "success_rate": 0.5, **({"eval_episodes": episodes} if episodes else {})}
    record = {"curve": [point], **({"curve_seed_offset": offset} if offset is not None else {})}
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(record))
    return str(path)


def test_runs_on_the_same_episodes_give_the_recorded_episode_count(tmp_path: Path) -> None:
    a, b = _run(tmp_path, "a", 10_000, 30), _run(tmp_path, "b", 10_000, 30)
    assert validation_episodes(_records(a, b), [5000], default_episodes=50) == {5000: 30}
    # curves that record no count fall back to the given one
    c, d = _run(tmp_path, "c", 10_000, None), _run(tmp_path, "d", 10_000, None)
    assert validation_episodes(_records(c, d), [5000], default_episodes=50) == {5000: 50}


def test_runs_on_different_validation_episodes_are_refused(tmp_path: Path) -> None:
    from sb3_dualsmc.common.evaluation import VALIDATION_SEED_OFFSET

    validation, held_out = _run(tmp_path, "a", VALIDATION_SEED_OFFSET, 50), _run(tmp_path, "b", None, 50)
    with pytest.raises(SystemExit, match="different validation episodes"):
        validation_episodes(_records(validation, held_out), [5000], default_episodes=50)
    fewer = _run(tmp_path, "c", VALIDATION_SEED_OFFSET, 20)
    with pytest.raises(SystemExit, match="different numbers of episodes"):
        validation_episodes(_records(validation, fewer), [5000], default_episodes=50)
