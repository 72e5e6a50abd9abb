"""Shared by the benchmark scripts: print a result table and merge it into a JSON file under a label."""

import json
from pathlib import Path
from typing import Any


def write_labelled(results: dict[str, Any], label: str, out: str | Path, width: int = 20) -> None:
    """
    Print ``results`` one ``key: value`` per line and store them as ``data[label]`` in the JSON file ``out`` (other
    labels kept, so that a file holds the baseline beside later versions).
    """
    for key, value in results.items():
        print(f"{key:>{width}}: {value:.2f}" if isinstance(value, float) else f"{key:>{width}}: {value}")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    data = json.loads(out.read_text()) if out.exists() else {}
    data[label] = results
    out.write_text(json.dumps(data, indent=2) + "\n")
    print(f"written to {out} under {label!r}")
